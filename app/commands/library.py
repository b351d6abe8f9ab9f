"""``palpate library``: the index of logs and the trainees' scores (SQLite, docs/library.md)."""

from __future__ import annotations

import argparse
import json
import sys

from app.commands._logtools import expand_logs, metadata_args


def register(sub) -> None:
    p = sub.add_parser(
        "library",
        help="the library of logs and trainees' scores: add, list, devices, trainees, scores",
        description=(
            "The library indexes logs (start time, duration, device, calibration, source, frames, "
            "intactness, markers, alerts, trial/operator/note) and keeps training scores, in one "
            "SQLite file: $PALPATE_LIBRARY, else library.sqlite in the user's data directory. "
            "Logs that record, simulate and the window write are added as they are written; the "
            "logs stay the data of record. A log moved or deleted is listed as missing."
        ),
    )
    lsub = p.add_subparsers(dest="library_command", metavar="SUBCOMMAND",
                            parser_class=type(p))
    p.set_defaults(handler=lambda args: _usage(p))

    a = lsub.add_parser("add", help="add logs (files, or directories searched for *.mcap)",
                        description="Index logs in the library. A directory adds every *.mcap "
                                    "under it. Adding a log again refreshes its entry; a log "
                                    "found at a new path takes over the entry of the same log "
                                    "whose file is gone (moved).")
    a.add_argument("paths", nargs="+", metavar="PATH", help="log files or directories")
    metadata_args(a)
    a.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    a.set_defaults(handler=run_add)

    ls = lsub.add_parser("list", help="list the indexed logs, oldest first",
                         description="List indexed logs, oldest first. A log whose file is gone "
                                     "shows as missing; one changed since it was indexed as changed.")
    ls.add_argument("--trial", default=None, metavar="T", help="only logs of this trial")
    ls.add_argument("--since", default=None, type=_since_arg, metavar="DATE",
                    help="only logs started at or after DATE (YYYY-MM-DD or YYYY-MM-DDTHH:MM, "
                         "local time unless it has a UTC offset)")
    ls.add_argument("--search", default=None, metavar="TEXT",
                    help="only logs whose path, trial, operator, note, source, device or markers "
                         "contain TEXT")
    ls.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    ls.set_defaults(handler=run_list)

    t = lsub.add_parser("trainees", help="list trainees with their number of scored sessions")
    t.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    t.set_defaults(handler=run_trainees)

    dv = lsub.add_parser("devices", help="each sensor's history: calibrations, equilibrations, tares, drift, faults",
                         description="One record per device id of the indexed logs: its sessions; the "
                                     "calibrations they embedded (file, creation date, the device each was "
                                     "made for, fit error: the file's [fit] rms_ratio_error, sessions); the "
                                     "equilibrations and the tares; each film's drift rate per session "
                                     "(counts per minute); per session the taxels the health checks masked "
                                     "(taxel_fault alerts); the calibration warnings and recalibrations asked "
                                     "for (docs/library.md).")
    dv.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    dv.set_defaults(handler=run_devices)

    s = lsub.add_parser("scores", help="one trainee's training scores, oldest first")
    s.add_argument("--trainee", required=True, metavar="NAME", help="the trainee's name")
    s.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    s.set_defaults(handler=run_scores)


def _usage(parser) -> int:
    parser.print_help(sys.stderr)
    return 2


def _since_arg(text: str) -> int:
    """--since: a date or date-time (local unless it has an offset) as Unix ns."""
    from datetime import datetime

    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a date: {text!r} (use YYYY-MM-DD or YYYY-MM-DDTHH:MM)") from None
    if when.tzinfo is None:
        when = when.astimezone()  # the user's local time
    return int(round(when.timestamp() * 1e6)) * 1000


def run_add(args) -> int:
    from app.library.entry import read_log_entry
    from app.library.store import Library
    from devices.errors import PalpateError

    results, failed = [], 0
    files = expand_logs(args.paths)
    with Library() as lib:
        for path in files:
            try:
                entry = read_log_entry(path)
            except (PalpateError, OSError, ValueError) as exc:
                failed += 1
                text = " ".join(str(exc).split())
                if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
                    text = f"{exc.filename}: {text}"
                print(f"palpate library add: error: {text}", file=sys.stderr)
                results.append({"path": path, "error": text})
                continue
            log_id, action = lib.add_log(entry, trial=args.trial, operator=args.operator,
                                         note=args.note)
            results.append({"path": entry.path, "id": log_id, "action": action})
    done = [r for r in results if "error" not in r]
    if args.json:
        print(json.dumps({"library": str(lib.path), "logs": results}))
    else:
        counts = {k: sum(r["action"] == k for r in done) for k in ("added", "updated", "moved")}
        print(f"palpate library add: {counts['added']} added, {counts['updated']} updated, "
              f"{counts['moved']} moved in {lib.path}" + (f"; {failed} not logs" if failed else ""))
    if not files:
        print("palpate library add: error: no *.mcap logs found in "
              f"{', '.join(args.paths)}", file=sys.stderr)
        return 2
    return 2 if failed else 0


def run_list(args) -> int:
    from app.library.store import Library

    with Library(writable=False) as lib:
        logs = lib.logs(trial=args.trial, since_unix_ns=args.since, text=args.search)
    if args.json:
        print(json.dumps({"library": str(lib.path), "logs": logs}))
        return 0
    if not logs:
        print(f"no logs in {lib.path}" + (" match" if (args.trial or args.since or args.search)
                                           else ""))
        return 0
    print(f"{'status':8} {'started (UTC)':19} {'duration':>9} {'frames':>9} {'lost':>5} "
          f"{'mk':>3} {'alerts':>6} {'trial':12} {'operator':12} path")
    for e in logs:
        state = e["status"] if e["status"] != "ok" else ("ok" if e["intact"] else "damaged")
        print(f"{state:8} {e['started_utc'][:19].replace('T', ' '):19} {e['duration_s']:8.1f}s "
              f"{e['frames']:9d} {e['lost_frames']:5d} {len(e['markers']):3d} "
              f"{sum(e['alerts'].values()):6d} {e['trial'][:12]:12} {e['operator'][:12]:12} "
              f"{e['path']}")
    missing = sum(e["missing"] for e in logs)
    print(f"{len(logs)} log(s) in {lib.path}" + (f"; {missing} missing" if missing else ""))
    return 0


def run_devices(args) -> int:
    from app.library.devices import device_history
    from app.library.store import Library

    with Library(writable=False) as lib:
        devices = device_history(lib)
    if args.json:
        print(json.dumps({"library": str(lib.path), "devices": devices}))
        return 0
    if not devices:
        print(f"no devices in {lib.path}")
    for d in devices:
        print(f"{d['device_id'] or '(no id)'}: {d['rows']}x{d['cols']} at {d['sample_rate_hz']:g} Hz, "
              f"{d['sessions']} session(s) {d['first_utc'][:10]} .. {d['last_utc'][:10]}")
        for c in d["calibrations"]:
            made_for = {None: "names no device", True: "made for this device"}.get(
                c["for_this_device"], f"made for {c['made_for']}")
            fit = "?" if c["fit_error"] is None else f"{c['fit_error']:.4f}"
            print(f"  calibration {c['file'] or c['sha256'][:12]} created {c['created'] or '?'} ({made_for}), "
                  f"fit error {fit} (RMS ratio): {c['sessions']} session(s), last {c['last_used_utc'][:19]}")
        for e in d["equilibrations"]:
            print(f"  equilibration of {e['date'] or '?'} measured on {e['measured_on'] or 'any device'} "
                  f"(gain sd {100 * (e['gain_sd'] or 0):.2g} %): applied in {e['sessions_applied']} session(s)")
        print(f"  tares {d['tares']} ({d['offset_tares']} re-read the offsets)")
        for film, x in d["max_drift_counts_per_min"].items():
            print(f"  fastest {film} film drift {x['counts_per_min']:g} counts/min at {x['taxel']} ({x['log']})")
        for w in d["warnings"][-3:]:
            print(f"  warning ({w['started_utc'][:19]}): {w['text']}")
        for w in d["recalibrations"]:
            print(f"  recalibration asked ({w['started_utc'][:19]}): {w['text']}")
        if d["faults"]:
            worst = ", ".join(f"{k} in {v}" for k, v in list(d["taxels_at_fault"].items())[:8])
            print(f"  taxel faults in {len(d['faults'])} session(s): {worst}")
        else:
            print("  no taxel fault found")
    return 0


def run_trainees(args) -> int:
    from app.library.store import Library

    with Library(writable=False) as lib:
        trainees = lib.trainees()
    if args.json:
        print(json.dumps({"library": str(lib.path), "trainees": trainees}))
        return 0
    if not trainees:
        print(f"no trainees in {lib.path}")
    for t in trainees:
        print(f"{t['name']}: {t['sessions']} session(s), hits {t['hits']}, misses {t['misses']}, "
              f"false marks {t['false_marks']}; last {t['last_utc'] or '-'}")
    return 0


def run_scores(args) -> int:
    from app.library.store import Library
    from devices.errors import InvalidValueError

    with Library(writable=False) as lib:
        scores = lib.scores(args.trainee)
        if scores is None:
            known = ", ".join(t["name"] for t in lib.trainees()) or "none yet"
            raise InvalidValueError(f"--trainee {args.trainee!r}: no such trainee in {lib.path} "
                                    f"(trainees: {known})")
    if args.json:
        print(json.dumps({"trainee": args.trainee, "scores": scores}))
        return 0
    for s in scores:
        err = s["localisation_error_mm"]
        print(f"{s['scored_utc']} {s['scenario']}: hits {s['hits']}, misses {s['misses']}, "
              f"false marks {s['false_marks']}, error {'-' if err is None else f'{err:.1f} mm'}, "
              f"{s['time_taken_s']:.0f} s, {s['grasps']} grasps ({s['via']})")
    return 0
