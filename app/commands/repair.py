"""``palpate repair``: rewrite a crashed or damaged log as a complete MCAP file."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "repair",
        help="rewrite a crashed or damaged log as a complete MCAP file any MCAP tool reads",
        description=(
            "Read everything that can still be read from LOG (a log cut short by a crash, or with "
            "damaged chunks) and write it to --out as a complete log: summary and indexes, the "
            "same schemas, channels, metadata and attachments, every readable message, and a "
            "'repair' event at each place frames were lost saying how many and why. LOG itself is "
            "never modified. `palpate info FIXED` then says what the repair lost."
        ),
    )
    p.add_argument("log", metavar="LOG", help="the log to repair (.mcap); only read")
    p.add_argument("--out", required=True, metavar="FIXED",
                   help="the repaired log to write (a new *.mcap file: never written over)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._common import sigterm_as_interrupt

    with sigterm_as_interrupt():  # a kill leaves no temporary file behind, as Ctrl-C does
        return _run(args)


def _run(args) -> int:
    from app.commands._logtools import open_log
    from devices.log.repair import repair_log
    from devices.outpath import atomic_output, check_log_path

    out = check_log_path(args.out, "--out")
    with open_log(args.log) as rec, atomic_output(out) as tmp:
        result = repair_log(rec, tmp)
    report = {"log": args.log, "out": str(out), "frames": result.frames,
              "lost_frames": result.lost_frames, "lost_frames_exact": result.lost_frames_exact,
              "damaged_chunks": result.damaged_chunks, "events": result.events}
    if args.json:
        print(json.dumps(report))
    else:
        more = "" if result.lost_frames_exact else " or more"
        print(f"palpate repair: wrote {result.frames} frames from {args.log} to {out}; "
              f"{result.lost_frames}{more} frames lost ({result.damaged_chunks} damaged chunks)")
    return 0
