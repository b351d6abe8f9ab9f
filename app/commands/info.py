"""``palpate info``: what a recording holds, whether it is intact, and what it lost."""

from __future__ import annotations

import argparse
import json
from typing import Any

LISTED = 10  # gaps and losses printed in the text form (all in --json, up to 1000 gaps)


def register(sub) -> None:
    p = sub.add_parser(
        "info",
        help="duration, frames, device, calibration, gaps and integrity of a recording",
        description=(
            "Describe a Palpate log (MCAP): duration, frames, the device and its calibration, "
            "gaps in the stream, corrupt packets, and whether the file is intact: every chunk "
            "is checked (one CRC pass over a closed log), and a damaged or torn log says how many "
            "frames it lost and where, or what cannot be known."
        ),
    )
    p.add_argument("log", metavar="LOG", help="recording to describe (.mcap)")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    p.add_argument("--verify", action="store_true", help=argparse.SUPPRESS)  # the default now
    p.set_defaults(handler=run)


def describe(rec) -> dict[str, Any]:
    """The facts ``palpate info --json`` prints (docs/cli.md)."""
    import hashlib

    from devices import device_codec
    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT

    check = rec.integrity()
    info = rec.info
    cal = rec.attachments.get(CALIBRATION_ATTACHMENT)
    dev = rec.attachments.get(DEVICE_ATTACHMENT)
    origin = rec.files_meta  # where the writer says the embedded files came from (absent before it did)
    repaired = _repaired(rec.repair_meta)
    lost = check.lost_frames + (repaired["lost_frames"] if repaired else 0)
    events = rec.events
    first = next(rec.blocks(), None)  # one chunk decoded: whether frames carry LSL time stamps
    return {
        "path": str(rec.path),
        "format_version": int(rec.recording_meta.get("format_version", "0") or 0),
        "software": rec.recording_meta.get("software", ""),
        "started_utc": rec.recording_meta.get("started_utc", ""),
        "source": rec.recording_meta.get("source", ""),
        "duration_s": rec.duration_s,
        "lsl_times": first is not None and first[0].lsl_time_s is not None,
        "frames": check.frames,
        "intact": check.intact,
        "lost_frames": lost,
        "lost_frames_exact": check.lost_frames_exact and (not repaired or repaired["exact"]),
        "written_frames": check.written_frames,
        "complete": rec.complete,
        "recovered_frames": 0 if rec.complete else check.frames,
        "damaged_chunks": check.damaged_chunks,
        "lost_bytes": check.lost_bytes,
        "lost_events": check.lost_events,
        "losses": [x.as_dict() for x in check.losses],
        "problems": list(check.problems),
        "unknown": check.unknown,
        "repaired": repaired,
        "rows": info.rows,
        "cols": info.cols,
        "pitch_mm": info.pitch_mm,
        "device": {
            **device_codec.to_json(info),
            "device_file": dev is not None,
            "device_file_origin": origin.get(DEVICE_ATTACHMENT) if dev is not None else None,
            "device_file_sha256": hashlib.sha256(dev.data).hexdigest() if dev is not None else None,
        },
        "calibration": None if cal is None else {
            "name": CALIBRATION_ATTACHMENT, "media_type": cal.media_type, "bytes": len(cal.data),
            "origin": origin.get(CALIBRATION_ATTACHMENT), "sha256": hashlib.sha256(cal.data).hexdigest(),
        },
        "gaps": [g.as_dict() for g in rec.gaps],
        "gap_count": rec.gap_count,
        "missing_frames": rec.missing_frames,
        "corrupt": rec.stats.corrupt,
        "dropped": rec.stats.dropped,
        "reconnects": rec.stats.reconnects,
        "skipped_before_hello": rec.stats.skipped_before_hello,
        "unread_at_reconnect": rec.stats.unread_at_reconnect,
        "dropped_inferred": rec.stats.dropped_inferred,
        "zero_frames": rec.stats.zero_frames,
        "events": len(events),
        "markers": sum(e.kind == "marker" for e in events),
        "health": _health(events),
        "poses": _poses(rec, events),
    }


def _poses(rec, events) -> dict[str, Any] | None:
    """The tool poses a log holds (docs/recording.md, "Tool poses"): how many, from what, when; None
    for a log without a pose source."""
    track = rec.poses
    silences = sum(e.kind == "pose_source" and e.data.get("state") == "silent" for e in events)
    if not len(track) and not rec.pose_channels and not silences:
        return None
    times = [r.time_s for r in track.records]
    return {"count": sum(r.matrix is not None for r in track.records),
            "jaw_angles": int(track.jaw_angle_deg.size),
            "sources": track.sources or list(rec.pose_channels), "names": track.names,
            "first_s": times[0] if times else None, "last_s": times[-1] if times else None,
            "silences": silences}


def _health(events) -> dict[str, Any]:
    """The sensor's health as the log's events say it: each taxel the taxel_fault alert named, with its fault
    and when it was first named (``analyze`` re-runs the checks); what was injected, in a simulated log."""
    from devices.emulator import SENSOR_FAULT_STATUS
    from devices.sensor_faults import SENSOR_FAULT_EVENT

    taxels: dict[str, dict[str, Any]] = {}
    raised = cleared = 0
    for e in events:
        if e.kind != "alert" or e.data.get("alert") != "taxel_fault":
            continue
        if e.data.get("state") == "cleared":
            cleared += 1
            continue
        raised += 1
        faults = dict(part.strip().split(" ", 1) for part in e.text.split(": ", 2)[-1].split(", ")
                      if part.strip().startswith("r") and " " in part.strip())
        for r, c in e.data.get("taxels", []):
            name = f"r{r}c{c}"
            entry = taxels.setdefault(name, {"name": name, "row": r, "col": c, "first_named_s": e.data.get("t_s"),
                                             "fault": None})
            entry["fault"] = faults.get(name, entry["fault"])
    injected = [e.data for e in events if e.kind == SENSOR_FAULT_EVENT]
    injected += [{"status": e.text} for e in events if e.kind == "status" and e.data.get("code") == SENSOR_FAULT_STATUS]
    return {"taxel_fault_raised": raised, "taxel_fault_cleared": cleared, "taxels": list(taxels.values()),
            "injected": injected}


def _repaired(meta: dict[str, str]) -> dict[str, Any] | None:
    """What ``palpate repair`` recorded about the log it rewrote (None: never repaired)."""
    if not meta:
        return None
    try:
        lost = int(meta.get("lost_frames", "0"))
    except ValueError:
        lost = 0
    return {"from": meta.get("repaired_from", ""), "utc": meta.get("repaired_utc", ""),
            "lost_frames": lost, "exact": meta.get("lost_frames_exact", "true") == "true",
            "software": meta.get("software", "")}


def integrity_lines(d: dict[str, Any]) -> list[str]:
    """How ``info`` and ``analyze`` say what a log lost (empty when it is intact and whole)."""
    out = []
    if d["repaired"]:
        r = d["repaired"]
        out.append(f"  repaired  from {r['from'] or '?'} ({r['software'] or '?'}, {r['utc'] or '?'}): "
                   f"{r['lost_frames']}{'' if r['exact'] else ' or more'} frames lost before the repair")
    if d["intact"]:
        return out
    more = "" if d["lost_frames_exact"] else " (at least)"
    written = d["written_frames"]
    of = f" of {written} written" if written is not None else ""
    out.append(f"  integrity {d['frames']} frames read, {d['lost_frames']} lost{more}{of}; "
               f"{d['damaged_chunks']} damaged chunks, {d['lost_bytes']} bytes unreadable")
    for x in d["losses"][:LISTED]:
        exact = "" if x["exact"] else " (estimated)"
        out.append(f"    at {x['time_s']:.3f} s: {x['frames']} frames{exact}: {x['why']}")
    if len(d["losses"]) > LISTED:
        out.append(f"    ... {len(d['losses']) - LISTED} more")
    damages = {x["why"] for x in d["losses"]}
    for p in d["problems"]:
        if p not in damages:
            out.append(f"    {p}")
    if d["lost_events"]:
        out.append(f"    {d['lost_events']} events lost with the damaged chunks")
    if d["unknown"]:
        out.append(f"    cannot be known: {d['unknown']}")
    return out


def status_text(d: dict[str, Any]) -> str:
    if d["intact"]:
        return "complete, intact" + (" (repaired)" if d["repaired"] else "")
    if not d["complete"]:
        return "RECOVERED: not closed (a crash, or still being written)"
    return "DAMAGED: complete but not intact"


def _provenance(origin: str | None, sha256: str) -> str:
    """Where an embedded file came from, and its hash (what tells two files apart)."""
    where = f"from {origin}" if origin else "origin not recorded (an older log)"
    return f"{where}, sha256 {sha256[:16]}"


def run(args) -> int:
    from app.commands._logtools import open_log
    from devices.device_codec import films_text

    with open_log(args.log) as rec:
        d = describe(rec)
    if args.json:
        print(json.dumps(d))
        return 0
    dev = d["device"]
    print(f"{d['path']}: {status_text(d)}")
    for line in integrity_lines(d):
        print(line)
    print(f"  started   {d['started_utc'] or '?'}  source {d['source'] or '?'}  "
          f"written by {d['software'] or '?'}")
    print(f"  duration  {d['duration_s']:.3f} s, {d['frames']} frames"
          + ("; each with its LSL time stamp" if d["lsl_times"] else ""))
    print(f"  device    {dev['device_id'] or '?'}: {dev['rows']} x {dev['cols']} taxels, "
          f"pitch {dev['pitch_mm']:g} mm, {dev['sample_rate_hz']:g} Hz, {films_text(dev)}")
    file_text = (f"embedded, {_provenance(dev['device_file_origin'], dev['device_file_sha256'])}"
                 if dev["device_file"] else "absent (analyze uses the shipped one)")
    print(f"  device file {file_text}")
    cal = d["calibration"]
    cal_text = (f"embedded ({cal['bytes']} bytes), {_provenance(cal['origin'], cal['sha256'])}" if cal
                else "absent (analyze uses the shipped one)")
    print(f"  calibration {cal_text}")
    print(f"  gaps      {d['gap_count']} ({d['missing_frames']} frames missing); corrupt packets "
          f"{d['corrupt']}, dropped {d['dropped']}, reconnects {d['reconnects']}, "
          f"skipped before HELLO {d['skipped_before_hello']}, unread at reconnects "
          f"{d['unread_at_reconnect']}")
    for g in d["gaps"][:LISTED]:
        print(f"    at {g['start_s']:.3f} s: {g['duration_s'] * 1000:.1f} ms, "
              f"{g['missing_frames']} frames")
    if d["gap_count"] > LISTED:
        print(f"    ... {d['gap_count'] - LISTED} more")
    print(f"  events    {d['events']} ({d['markers']} markers)")
    if d["poses"] is not None:
        ps = d["poses"]
        span = (f", {ps['first_s']:.3f} .. {ps['last_s']:.3f} s" if ps["first_s"] is not None else "")
        print(f"  poses     {ps['count']} tool poses ({', '.join(ps['names']) or 'none'}) and "
              f"{ps['jaw_angles']} jaw angles from {', '.join(ps['sources']) or '?'}{span}; "
              f"silent {ps['silences']} times")
    h = d["health"]
    if h["taxels"]:
        named = ", ".join(f"{t['name']} {t['fault'] or '?'} (from {t['first_named_s']:.2f} s)" for t in h["taxels"][:8])
        more = f" and {len(h['taxels']) - 8} more" if len(h["taxels"]) > 8 else ""
        print(f"  health    {len(h['taxels'])} taxels at fault: {named}{more}")
    else:
        print("  health    no taxel fault alerted")
    if h["injected"]:
        print(f"  injected  {len(h['injected'])} sensor faults (the truth of a simulated log): "
              + ", ".join(x.get("fault", "") + " " + x.get("name", x.get("status", "")) for x in h["injected"][:8]))
    return 0
