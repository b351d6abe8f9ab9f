"""``palpate info``: what a recording holds, and whether it is complete or recovered."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "info",
        help="duration, frames, device, calibration and gaps of a recording",
        description=(
            "Describe a Palpate log (MCAP): duration, frames, the device and its calibration, "
            "gaps in the stream, corrupt packets, and whether the file is complete or was "
            "recovered after a crash (then: how many frames came back)."
        ),
    )
    p.add_argument("log", metavar="LOG", help="recording to describe (.mcap)")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    p.add_argument("--verify", action="store_true",
                   help="also read every chunk and check its CRC (slower: reads the whole file)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._logtools import open_log

    with open_log(args.log) as rec:
        verified = rec.verify() if args.verify else None
        d = rec.describe()
        if verified is not None:
            d["verify"] = verified
    if args.json:
        print(json.dumps(d))
        return 0
    dev = d["device"]
    print(f"{d['path']}: {'complete' if d['complete'] else 'RECOVERED: not closed (a crash, or still being written)'}")
    if not d["complete"]:
        print(f"  recovered {d['recovered_frames']} frames; {d['lost_bytes']} bytes at the end "
              f"could not be read, {d['corrupt_chunks']} damaged chunks skipped")
    print(f"  started   {d['started_utc'] or '?'}  source {d['source'] or '?'}")
    print(f"  duration  {d['duration_s']:.3f} s, {d['frames']} frames")
    print(f"  device    {dev['device_id'] or '?'}: {dev['rows']} x {dev['cols']} taxels, "
          f"pitch {dev['pitch_mm']:g} mm, {dev['sample_rate_hz']:g} Hz, "
          f"volts/count {dev['volts_per_count'][0]:g} / {dev['volts_per_count'][1]:g}, "
          f"device file {'embedded' if dev['device_file'] else 'absent'}")
    cal = d["calibration"]
    cal_text = f"embedded ({cal['bytes']} bytes)" if cal else "absent"
    print(f"  calibration {cal_text}")
    print(f"  gaps      {d['gap_count']} ({d['missing_frames']} frames missing); corrupt packets "
          f"{d['corrupt']}, dropped {d['dropped']}, reconnects {d['reconnects']}")
    for g in d["gaps"][:10]:
        print(f"    at {g['start_s']:.3f} s: {g['duration_s'] * 1000:.1f} ms, "
              f"{g['missing_frames']} frames")
    if d["gap_count"] > 10:
        print(f"    ... {d['gap_count'] - 10} more")
    print(f"  events    {d['events']} ({d['markers']} markers)")
    if verified is not None:
        print(f"  verify    {'OK' if verified['ok'] else 'FAILED'}: {verified['frames_read']} frames "
              f"read, {verified['damaged_chunks']} damaged chunks")
    return 0
