"""Each sensor's history in the library: one record per device id, from the logs indexed for it.

What the index holds of a sensor (``palpate library devices``): its sessions
(logs), the calibrations they embedded (by SHA-256 and creation date, with the
sessions that used each), and the taxels the health checks found at fault in
each session (the ``taxel_fault`` alert's raised edges, which name them). The
logs stay the data of record: a calibration's fit error, equilibrations and
drift rates are in the logs (``palpate analyze``), not yet in the index.
"""

from __future__ import annotations

import re
from typing import Any

_TAXEL = re.compile(r"\b(r\d+c\d+) ([a-z ]+?)(?=,|$| and )")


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
            "faults": []})
        rec["sessions"] += 1
        rec["last_utc"] = log["started_utc"]
        cal = log["calibration"]
        if cal is not None:
            known = next((c for c in rec["calibrations"] if c["sha256"] == cal["sha256"]), None)
            if known is None:
                known = {"sha256": cal["sha256"], "created": cal["created"], "sessions": 0,
                         "first_used_utc": log["started_utc"]}
                rec["calibrations"].append(known)
            known["sessions"] += 1
            known["last_used_utc"] = log["started_utc"]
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
    return sorted(devices.values(), key=lambda r: r["device_id"])
