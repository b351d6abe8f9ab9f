"""Each sensor's history in the library: one record per device id, from the logs indexed for it.

What the index holds of a sensor (``palpate library devices``), all read from its logs:

- its sessions (logs), oldest first;
- the calibrations they embedded: the file each came from (as the log recorded it),
  its creation date, the device it says it was made for, its fit error (the
  calibration file's ``[fit] rms_ratio_error``: the RMS over its samples of the
  measured minus the fitted force ratio) and the sessions that used it;
- its equilibrations: each calibration's ``[equilibration]`` (the per-taxel film gains,
  measured on one device, dated by that calibration), with the sessions it was applied
  in; and per session the pipeline's tares (zeroings: automatic after 2 s of quiet,
  or asked for) and of those the ones that re-read the ADC offsets;
- each film's drift rate per session (counts per minute, from the offsets the health
  stage tracks against the neighbours out of contact) from the log's closing ``health`` event;
- the taxels the health checks found at fault in each session (the ``taxel_fault``
  alert's raised edges, which name them), with a count per taxel over the sessions;
- the warnings said when its sources opened (a calibration for another device, or too
  old) and the recalibrations asked for (a gain that moved beyond the calibration's
  uncertainty).
"""

from __future__ import annotations

import re
from typing import Any

_TAXEL = re.compile(r"\b(r\d+c\d+) ([a-z ]+?)(?=,|$| and )")
FIT_ERROR = "[fit] rms_ratio_error"  # which number of a calibration file is its fit error


def fault_taxels(message: str) -> dict[str, str]:
    """``{"r3c3": "dead", ...}`` from a taxel_fault alert's message (``taxel fault: 2 taxels masked: r3c3 dead, ...``)."""
    named = message.split("masked: ", 1)[-1] if "masked: " in message else ""
    return {m.group(1): m.group(2).strip() for m in _TAXEL.finditer(named)}


def device_history(lib) -> list[dict[str, Any]]:
    """One record per device id, sessions oldest first (``library devices --json``)."""
    logs = lib.logs()
    faults: dict[int, list[dict[str, Any]]] = {}
    for e in lib._rows("SELECT log_id, time_s, text FROM log_events WHERE kind = 'alert' "
                       "AND alert = 'taxel_fault' AND active = 1 ORDER BY log_id, time_s"):
        faults.setdefault(e["log_id"], []).append({"time_s": e["time_s"], "taxels": fault_taxels(e["text"])})
    devices: dict[str, dict[str, Any]] = {}
    for log in logs:
        d = log["device"]
        rec = devices.setdefault(d["device_id"], {
            "device_id": d["device_id"], "rows": d["rows"], "cols": d["cols"], "sample_rate_hz": d["sample_rate_hz"],
            "sessions": 0, "first_utc": log["started_utc"], "last_utc": log["started_utc"], "calibrations": [],
            "equilibrations": [], "history": [], "faults": [], "warnings": [], "recalibrations": []})
        rec["sessions"] += 1
        rec["last_utc"] = log["started_utc"]
        health = log.get("health") or {}
        _calibration(rec, log, d["device_id"], health)
        rec["history"].append(_session(log, health))
        for e in log.get("sensor_events", []):
            (rec["recalibrations"] if e["kind"] == "recalibrate" else rec["warnings"]).append(
                {"log": log["path"], "started_utc": log["started_utc"], "time_s": e["time_s"], "text": e["text"]})
        found = faults.get(log["id"])
        if found:
            taxels: dict[str, str] = {}
            for edge in found:
                taxels.update(edge["taxels"])
            rec["faults"].append({"log": log["path"], "started_utc": log["started_utc"],
                                  "first_s": found[0]["time_s"], "taxels": taxels})
    for rec in devices.values():
        counts: dict[str, int] = {}
        for session in rec["faults"]:
            for name in session["taxels"]:
                counts[name] = counts.get(name, 0) + 1
        rec["taxels_at_fault"] = dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
        rec["tares"] = sum(s["tares"] or 0 for s in rec["history"])
        rec["offset_tares"] = sum(s["offset_tares"] or 0 for s in rec["history"])
        rec["max_drift_counts_per_min"] = _max_drift(rec["history"])
    return sorted(devices.values(), key=lambda r: r["device_id"])


def _calibration(rec: dict, log: dict, device_id: str, health: dict) -> None:
    """The log's calibration (and its equilibration) into the device's lists, counted per session."""
    cal = log["calibration"]
    if cal is None:
        return
    detail = log.get("calibration_detail") or {}
    known = next((c for c in rec["calibrations"] if c["sha256"] == cal["sha256"]), None)
    if known is None:
        made_for = detail.get("device_id")
        known = {"sha256": cal["sha256"], "created": cal["created"], "file": detail.get("file"),
                 "made_for": made_for, "for_this_device": None if made_for is None else made_for == device_id,
                 "fit_error": detail.get("fit_rms_ratio_error"), "fit_error_is": FIT_ERROR,
                 "sessions": 0, "first_used_utc": log["started_utc"]}
        rec["calibrations"].append(known)
        eq = detail.get("equilibration")
        if eq is not None:
            rec["equilibrations"].append({"calibration_sha256": cal["sha256"], "date": cal["created"],
                                          "measured_on": eq.get("device_id"), "source": eq.get("source"),
                                          "gain_sd": eq.get("gain_sd"), "sessions_applied": 0})
    known["sessions"] += 1
    known["last_used_utc"] = log["started_utc"]
    note = health.get("equilibration") or ""
    if note.startswith("equilibrated for"):
        for eq in rec["equilibrations"]:
            if eq["calibration_sha256"] == cal["sha256"]:
                eq["sessions_applied"] += 1


def _session(log: dict, health: dict) -> dict:
    """One session's line of the device's history (None where its log holds no health record)."""
    return {"log": log["path"], "started_utc": log["started_utc"], "duration_s": log["duration_s"],
            "calibration_sha256": None if log["calibration"] is None else log["calibration"]["sha256"],
            "equilibration": health.get("equilibration"), "tares": health.get("tares"),
            "offset_tares": health.get("offset_tares"), "drift_counts_per_min": health.get("drift_counts_per_min"),
            "masked": health.get("masked")}


def _max_drift(history: list[dict]) -> dict[str, dict]:
    """Per film, the session and taxel of the fastest drift over the device's sessions."""
    out: dict[str, dict] = {}
    for s in history:
        for film, d in (s["drift_counts_per_min"] or {}).items():
            if d is not None and (film not in out or abs(d["max_counts_per_min"]) > abs(out[film]["counts_per_min"])):
                out[film] = {"counts_per_min": d["max_counts_per_min"], "taxel": d["taxel"], "log": s["log"]}
    return out
