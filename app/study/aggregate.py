"""The study across its sessions: totals, pooled force percentiles, alerts, moduli per class.

Computed from the per-session results in the order of the logs given, so the
aggregate is the same whichever worker finished first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.study.session import PLOT_KEY, percentiles


def aggregate(sessions: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [s for s in sessions if s.get("ok")]
    forces = [np.asarray(s[PLOT_KEY]["grasp_force_n"], dtype=np.float64) for s in ok]
    pooled = np.concatenate(forces) if forces else np.zeros(0)
    pooled = pooled[np.isfinite(pooled)]
    alerts: dict[str, int] = {}
    recorded: dict[str, int] = {}
    for s in ok:
        for k, v in s["alerts_by_kind"].items():
            alerts[k] = alerts.get(k, 0) + v
        for k, v in s["recorded_alerts_by_kind"].items():
            recorded[k] = recorded.get(k, 0) + v
    by_class: dict[str, list[float]] = {}
    for s in ok:
        for _row, _col, modulus, _flag, klass in s[PLOT_KEY]["taxels"]:
            if klass is not None and modulus is not None:
                by_class.setdefault(klass, []).append(modulus)
    names = list(ok[0]["median_modulus_kpa_by_class"]) if ok else []
    peak = max(ok, key=lambda s: s["max_grasp_force_n"], default=None)
    return {
        "sessions": len(sessions),
        "failed": len(sessions) - len(ok),
        "duration_s": float(sum(s["duration_s"] for s in ok)),
        "frames": int(sum(s["frames"] for s in ok)),
        "lost_frames": int(sum(s["lost_frames"] for s in ok)),
        "maps": int(sum(s["maps"] for s in ok)),
        "max_grasp_force_n": None if peak is None else peak["max_grasp_force_n"],
        "max_grasp_force_path": None if peak is None else peak["path"],
        "grasp_force_percentiles_n": percentiles(pooled),
        "time_above_overforce_s": float(sum(s["time_above_overforce_s"] for s in ok)),
        "alerts_by_kind": dict(sorted(alerts.items())),
        "recorded_alerts_by_kind": dict(sorted(recorded.items())),
        "median_modulus_kpa_by_class": {
            n: (float(np.median(by_class[n])) if by_class.get(n) else None) for n in names},
        "stiffest_spot": _stiffest(ok),
    }


def _stiffest(ok: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The stiffest spot of the study: stiffer than measurable first, then the highest modulus."""
    best, best_key = None, None
    for s in ok:
        spot = s["stiffest_spot"]
        if spot is None:
            continue
        key = (1, 0.0) if spot["modulus_kpa"] is None else (0, spot["modulus_kpa"])
        if best_key is None or key > best_key:
            best, best_key = {"path": s["path"], **spot}, key
    return best
