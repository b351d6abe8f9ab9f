"""One log of a study: the unit of work, run in this process or on a Dask worker.

``study_log`` opens the log, runs the feedback pipeline over it with
``sim.analysis`` (the same run as ``palpate analyze``) and reduces it to the
numbers a study compares: force (peak, percentiles, time above the overforce
limit), alerts by kind, median modulus per softness class and the stiffest
spot. It returns plain data (floats, ints, strings, lists), so the answer is
the same to the last digit wherever it runs; the one exception is what only the
report draws (``PLOT_KEY``: per-map times and forces as compact numpy arrays,
never in ``--json``). Any failure becomes
``{"path", "ok": False, "error"}``: one bad log never stops a study.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

FORCE_PERCENTILES = (50, 90, 95, 99)
PLOT_KEY = "plot_data"  # what only the report draws; not part of --json


def study_log(path: str, calibration: tuple[str, bytes] | None = None,
              progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """The study's numbers for one log; a failure is reported in the result, never raised."""
    try:
        return _study_log(path, calibration, progress)
    except Exception as exc:  # noqa: BLE001 - reported per log, the study goes on
        text = " ".join((str(exc) or type(exc).__name__).split())
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
            text = f"{exc.filename}: {text}"
        return {"path": str(path), "ok": False, "error": text}


def _study_log(path, calibration, progress) -> dict[str, Any]:
    from app.library.entry import alert_event, log_losses
    from app.sensor_watch import sensor_summary
    from devices.log import open_recording
    from sim.analysis import LogAnalysis, pipeline_for_recording

    with open_recording(path) as rec:
        pipeline, sources = pipeline_for_recording(rec, calibration)
        analysis = LogAnalysis(pipeline, keep_alerts=False)  # the edges as marks: a study counts and plots them
        # 4 + 8 bytes a window, in two growing buffers (lists of Python floats took 64 bytes a
        # window; two small arrays a block took 23, 33 MB for a 10-hour log)
        map_time_s = array("f")
        force_n = array("d")
        duration = max(rec.duration_s, 1e-9)
        for block, t_s in rec.blocks():
            maps = analysis.feed(block)
            map_time_s.extend(m.t_s for m in maps)
            force_n.extend(m.grasp_force_n for m in maps)
            if progress is not None:
                progress(min(float(t_s[-1]) / duration, 1.0))
        out = analysis.result()
        recorded = {}
        markers = []
        for e in rec.events:
            if e.kind == "alert":
                kind, raised = alert_event(e.data)
                if raised:
                    recorded[kind] = recorded.get(kind, 0) + 1
            elif e.kind == "marker":
                markers.append([_num(e.time_s), e.text])
        intact, lost = log_losses(rec)
        facts = {
            "path": str(rec.path), "ok": True, "error": None,
            "started_utc": rec.recording_meta.get("started_utc", ""),
            "source": rec.recording_meta.get("source", ""),
            "device_id": rec.info.device_id, "rows": rec.info.rows, "cols": rec.info.cols,
            "pitch_mm": rec.info.pitch_mm,
            "duration_s": rec.duration_s, "frames": rec.frames, "lost_frames": lost,
            "complete": rec.complete, "intact": intact,
            "device_file": sources["device_file"], "calibration": sources["calibration"],
        }
    hop_s = pipeline.hop_frames / pipeline.device.sample_rate_hz
    limit_n = float(pipeline.settings.alerts.of("overforce").on_n)
    force = np.frombuffer(force_n, np.float64) if len(force_n) else np.empty(0)
    finite = force[np.isfinite(force)]
    alerts_by_kind: dict[str, int] = {}
    for _t, kind, raised in analysis.alert_marks:
        if raised:
            alerts_by_kind[kind] = alerts_by_kind.get(kind, 0) + 1
    taxels = out["taxels"]
    by_class = _median_by_class(taxels, list(pipeline.classes.names))
    return {
        **facts,
        "maps": out["maps"], "hop_s": hop_s,
        "max_grasp_force_n": out["frame_stats"]["max_grasp_force_n"],
        "grasp_force_percentiles_n": percentiles(finite),
        "overforce_limit_n": limit_n,
        "time_above_overforce_s": float(np.count_nonzero(finite > limit_n)) * hop_s,
        "alerts_by_kind": dict(sorted(alerts_by_kind.items())),
        "recorded_alerts_by_kind": dict(sorted(recorded.items())),
        "markers": len(markers),
        "taxels_by_class": by_class["count"],
        "median_modulus_kpa_by_class": by_class["median"],
        "stiffest_spot": stiffest_spot(taxels),
        # the sensor as its log's health event records it (tares, equilibration, drift per film, masked)
        "sensor": sensor_summary(analysis.health, pipeline),
        PLOT_KEY: {
            # arrays, not lists: an hour of log is 144 000 windows (1.7 MB here, not 9 MB)
            "map_time_s": (np.frombuffer(map_time_s, np.float32) if len(map_time_s)
                           else np.empty(0, np.float32)),
            "grasp_force_n": force,
            "alerts": [list(mark) for mark in analysis.alert_marks],
            "markers": markers,
            "taxels": [[t["row"], t["col"], t.get("modulus_kpa"), t["flag"], t.get("class")]
                       for t in taxels],
        },
    }


def percentiles(values: np.ndarray) -> dict[str, float | None]:
    if not values.size:
        return {f"p{p}": None for p in FORCE_PERCENTILES}
    q = np.percentile(values, FORCE_PERCENTILES)
    return {f"p{p}": float(v) for p, v in zip(FORCE_PERCENTILES, q, strict=True)}


def _median_by_class(taxels: list[dict], names: list[str]) -> dict[str, dict]:
    """Per softness class: how many taxels' medians fall in it and the median of their moduli."""
    count: dict[str, int] = {}
    values: dict[str, list[float]] = {n: [] for n in names}
    for t in taxels:  # a force-only sensor's taxels have no modulus or class
        key = t.get("class") or t["flag"] or "no reading"
        count[key] = count.get(key, 0) + 1
        if t.get("class") is not None and t.get("modulus_kpa") is not None:
            values[t["class"]].append(t["modulus_kpa"])
    median = {n: (float(np.median(v)) if v else None) for n, v in values.items()}
    return {"count": count, "median": median}


def stiffest_spot(taxels: list[dict]) -> dict[str, Any] | None:
    """The stiffest taxel of a session's median map and its contrast.

    Stiffer than measurable outranks every in-range reading (its modulus and
    contrast are then null). ``background_kpa`` is the median of all in-range
    taxel medians; ``contrast`` the spot's modulus over it.
    """
    in_range = [t for t in taxels if t.get("modulus_kpa") is not None]
    background = float(np.median([t["modulus_kpa"] for t in in_range])) if in_range else None
    over = [t for t in taxels if t["flag"] == "stiffer than measurable"]
    if over:
        spot = over[0]
    elif in_range:
        spot = max(in_range, key=lambda t: t["modulus_kpa"])  # first of equals, row-major
    else:
        return None
    modulus = spot["modulus_kpa"]
    return {"row": spot["row"], "col": spot["col"], "modulus_kpa": modulus, "flag": spot["flag"],
            "class": spot["class"], "background_kpa": background,
            "contrast": (modulus / background) if (modulus is not None and background) else None}


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None
