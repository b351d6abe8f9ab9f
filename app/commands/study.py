"""``palpate study``: many logs through one pipeline, per session and in aggregate, optionally on Dask."""

from __future__ import annotations

import json
import os
import sys

from app.commands._common import int_arg, sigterm_as_interrupt

MAX_WORKERS = 256


def register(sub) -> None:
    p = sub.add_parser(
        "study",
        help="analyse many logs (per session and in aggregate), optionally on Dask; HTML report",
        description=(
            "Run the feedback pipeline over every log (the device file and calibration embedded "
            "in each, or --calibration for all) and report per session and in aggregate: "
            "duration, frames, lost frames, peak and percentiles of grasp force, time above the "
            "overforce limit, alerts by kind, median modulus per softness class, the stiffest "
            "spot and its contrast. One log is one task: --workers N runs N worker processes on "
            "this machine (Dask, 127.0.0.1 only), --scheduler an existing Dask cluster whose "
            "workers see the same paths. A log that fails is reported with its error; the exit "
            "status is then 1. See docs/study.md."
        ),
    )
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="logs (.mcap), or directories searched for *.mcap")
    p.add_argument("--trial", default=None, metavar="T",
                   help="also every log of this trial in the library")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int_arg(1, MAX_WORKERS), default=1, metavar="N",
                       help="worker processes on this machine (default 1: no Dask, in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--dashboard", default=None, metavar="HOST:PORT",
                   help="with --workers N > 1: serve the Dask dashboard there (default: none)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="analyse every log with this calibration file instead of its own")
    p.add_argument("--report", default=None, metavar="FILE.html",
                   help="write a self-contained HTML report with plots")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    p.set_defaults(handler=run)


def _logs(args) -> list[str]:
    from app.commands._logtools import expand_logs
    from devices.errors import InvalidValueError

    logs = [os.path.abspath(p) for p in expand_logs(args.logs)]  # workers need no knowledge of our cwd
    if args.trial is not None:
        from app.library.store import Library

        with Library(writable=False) as lib:
            found = [e["path"] for e in lib.logs(trial=args.trial)]
        if not found:
            raise InvalidValueError(f"--trial {args.trial!r}: no logs of that trial in {lib.path}")
        logs += [p for p in found if p not in logs]
    if not logs:
        raise InvalidValueError("no logs to study: give LOG files or directories, or --trial T")
    return logs


def _check_report(report: str | None, logs: list[str]) -> None:
    from pathlib import Path

    from app.commands._logtools import check_not_the_log
    from devices.errors import InvalidValueError

    if report is None:
        return
    path = Path(report)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InvalidValueError(f"--report {report}: name an .html file")
    if path.is_dir() or not path.parent.is_dir():
        raise InvalidValueError(f"--report {report}: no such directory {path.parent}"
                                if not path.parent.is_dir() else f"--report {report}: is a directory")
    for log in logs:
        check_not_the_log(report, log, "--report")


def _check_dashboard(args) -> None:
    import importlib.util

    from devices.errors import InvalidValueError

    if args.scheduler is not None or args.workers == 1:
        raise InvalidValueError("--dashboard needs --workers N with N > 1 (a local cluster)")
    if importlib.util.find_spec("bokeh") is None:
        raise InvalidValueError("--dashboard needs the bokeh package (pip install bokeh)")


def run(args) -> int:
    from app.commands._logtools import Progress
    from app.study.aggregate import aggregate
    from app.study.run import run_study
    from app.study.session import PLOT_KEY

    logs = _logs(args)
    _check_report(args.report, logs)
    calibration = None
    if args.calibration is not None:
        from pathlib import Path

        from sim.pipeline_files import calibration_from_bytes

        cal = Path(args.calibration)
        try:
            data = cal.read_bytes()
        except OSError as exc:
            raise OSError(exc.errno, f"--calibration: {exc.strerror}", str(cal)) from None
        calibration_from_bytes(data, str(cal))  # a bad file is one line now, not one per log
        calibration = (cal.name, data)
    if args.dashboard is not None:
        _check_dashboard(args)
    workers = min(args.workers, len(logs))  # a worker without a log to study is only start-up time
    progress = Progress(f"study of {len(logs)} log(s)")
    try:
        with sigterm_as_interrupt():  # a kill closes the local cluster: no orphaned workers
            sessions = run_study(logs, workers=workers, scheduler=args.scheduler,
                                 calibration=calibration, dashboard=args.dashboard, progress=progress)
    finally:
        progress.done()
    summary = aggregate(sessions)
    if args.report is not None:
        from app.study.report import render_report, write_report

        rprogress = Progress("report")
        try:
            text = render_report(sessions, summary, title=f"Palpate study of {len(logs)} log(s)",
                                 progress=rprogress)
        finally:
            rprogress.done()
        write_report(args.report, text)
    public = [{k: v for k, v in s.items() if k != PLOT_KEY} for s in sessions]
    if args.json:
        print(json.dumps({"sessions": public, "aggregate": summary}, allow_nan=False))
    else:
        _print_text(public, summary)
    if args.report is not None:
        print(f"palpate study: wrote the report to {args.report}", file=sys.stderr)
    return 1 if summary["failed"] else 0


def _print_text(sessions, summary) -> None:
    def f(x, d=2):
        return "-" if x is None else f"{x:.{d}f}"

    for s in sessions:
        if not s["ok"]:
            print(f"{s['path']}: FAILED: {s['error']}")
            continue
        spot = s["stiffest_spot"]
        spot_text = "-" if spot is None else (
            f"{f(spot['modulus_kpa'], 1)} kPa at ({spot['row']}, {spot['col']}), contrast "
            f"{f(spot['contrast'])}" if spot["modulus_kpa"] is not None else
            f"{spot['flag']} at ({spot['row']}, {spot['col']})")
        alerts = ", ".join(f"{k} {v}" for k, v in s["alerts_by_kind"].items()) or "none"
        print(f"{s['path']}: {s['duration_s']:.1f} s, {s['frames']} frames, {s['lost_frames']} lost; "
              f"peak {f(s['max_grasp_force_n'])} N, p95 {f(s['grasp_force_percentiles_n']['p95'])} N, "
              f"{f(s['time_above_overforce_s'])} s above {s['overforce_limit_n']:g} N; alerts {alerts}; "
              f"stiffest {spot_text}")
    pct = summary["grasp_force_percentiles_n"]
    classes = ", ".join(f"{k} {f(v, 1)}" for k, v in summary["median_modulus_kpa_by_class"].items())
    print(f"study: {summary['sessions']} log(s), {summary['failed']} failed; {summary['duration_s']:.1f} s, "
          f"{summary['frames']} frames, {summary['lost_frames']} lost; peak {f(summary['max_grasp_force_n'])} N, "
          f"p50/p90/p99 {f(pct['p50'])}/{f(pct['p90'])}/{f(pct['p99'])} N, "
          f"{f(summary['time_above_overforce_s'])} s above the limit; median kPa by class: {classes}")
