"""``palpate record``: record a source into a Palpate log (MCAP), headless (``app.headless``)."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import pose_args
from app.commands._logtools import duration_arg, metadata_args


def register(sub) -> None:
    p = sub.add_parser(
        "record",
        help="record a sensor (serial port, LSL stream, simulator) into a log (.mcap)",
        description=(
            "Record the frames, state changes and STATUS packets of a sensor (--source SPEC, or "
            "--port PATH for serial:PATH) into a Palpate log (MCAP), with the device file and "
            "calibration the pipeline reads with embedded (and where they came from: `palpate "
            "info` says), and the alerts the pipeline raises on it as events: the same session "
            "the window and `palpate stream` run. Each line on standard input is a marker with "
            "that text; --marker-at adds markers at set times. Stops after --duration seconds "
            "from the first frame, at the end of a log, or on Ctrl-C / SIGTERM / SIGHUP (any "
            "number of them: the log is always closed); a source that delivers nothing for 10 s "
            "is an error naming what it waited for. The log is flushed every 0.1 s, so even a "
            "crash keeps all but the last moments. --pose records the tool's poses from a tracker "
            "(OpenIGTLink, JSON lines, LSL) beside the frames, on their clock."
        ),
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--source", metavar="SPEC",
                       help="serial:PATH, lsl:NAME (a PVDF stream, docs/lsl.md), sim:NAME or log:FILE")
    which.add_argument("--port", metavar="PATH",
                       help="serial port of the sensor or an emulator's link (= --source serial:PATH)")
    p.add_argument("--out", default=None, metavar="LOG",
                   help="log to write, a new *.mcap file (default: a dated file in the user's data "
                        "directory)")
    p.add_argument("--duration", type=duration_arg, default=None, metavar="S",
                   help="seconds to record from the first frame (default: until Ctrl-C)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="device file to read with and embed (default: the shipped default device; "
                        "not with log:, which reads with the one it embeds); a serial board is read as its "
                        "[wire] section says, an LSL stream without desc/palpate as it describes")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration file to read with and embed (default: the shipped calibration; "
                        "not with log:, which reads with the one it embeds)")
    p.add_argument("--marker-at", type=_marker, action="append", default=[], metavar="S=TEXT",
                   help="a marker with TEXT at S seconds from the first frame (repeatable)")
    pose_args(p)
    metadata_args(p)
    p.add_argument("--baudrate", type=int, default=None, metavar="BAUD", help=argparse.SUPPRESS)
    p.set_defaults(handler=run)


def _marker(text: str) -> tuple[float, str]:
    """``S=TEXT``: a marker at S seconds (>= 0) from the first frame."""
    import math

    at, sep, label = text.partition("=")
    try:
        seconds = float(at)
    except ValueError:
        seconds = math.nan
    if not sep or not label.strip() or not (math.isfinite(seconds) and seconds >= 0):
        raise argparse.ArgumentTypeError(f"expected S=TEXT with S seconds >= 0 and some text, got {text!r}")
    return seconds, label.strip()


def _device_file_warning(files, info, device_file) -> str | None:
    """A warning when the sensor is not the device the device file describes (no alerts; analyze
    would refuse the log)."""
    device = files.device_config
    if info is None or (info.rows, info.cols, info.sample_rate_hz) == (device.rows, device.cols,
                                                                       device.sample_rate_hz):
        return None
    name = device_file or "the shipped default device file"
    return (f"palpate record: warning: {name} describes {device.rows}x{device.cols} at "
            f"{device.sample_rate_hz:g} Hz, the sensor sends {info.rows}x{info.cols} at "
            f"{info.sample_rate_hz:g} Hz; frames are recorded without alerts, but `palpate analyze` "
            "needs its device file: record again with --device-file")


def run(args) -> int:
    from app.commands._common import stop_writing_on_signal

    with stop_writing_on_signal() as stop:  # every signal only stops the loop: the log always closes
        return _run(args, stop)


def _run(args, stop) -> int:
    from app.headless import (
        HeadlessOptions,
        attach_pose,
        open_session,
        pose_summary,
        run_headless,
        stdin_lines,
    )
    from app.library import index_written_log
    from app.library.entry import session_event_data
    from app.sources import parse_source_spec
    from devices.errors import InvalidValueError
    from devices.outpath import check_log_path

    spec = args.source or f"serial:{args.port}"
    kind, target = parse_source_spec(spec)
    where = target if kind.name == "serial" else spec
    if args.out is not None:
        check_log_path(args.out, "--out")
    late = [f"{s:g}={t}" for s, t in args.marker_at if args.duration is not None and s > args.duration]
    if late:
        raise InvalidValueError(f"--marker-at {late[0]}: after the end of the recording (--duration "
                                f"{args.duration:g})")
    backend, opened, session = open_session(spec, args.device_file, args.calibration,
                                            baudrate=args.baudrate)
    attach_pose(session, args.pose, args.jaw_from_pose,
                lambda line: print(f"palpate record: {line}", file=sys.stderr, flush=True))
    metadata = session_event_data(args.trial, args.operator, args.note)
    session.start_recording(backend.make_recorder(
        session, path=args.out, label="palpate-record", source_name=spec, session_data=metadata,
        index=lambda path: index_written_log(path, prog="palpate record"),
        open_at_first_frame=True))  # a signal before the first frame: no log, nothing recorded

    def warn(_text: str) -> None:
        warning = _device_file_warning(opened.files, session.info, args.device_file)
        if warning:
            print(warning, file=sys.stderr, flush=True)

    end = run_headless(session, HeadlessOptions(
        duration_s=args.duration, scheduled_markers=list(args.marker_at), typed_markers=stdin_lines(),
        on_warning=warn, describe=where,
        on_sensor_warning=lambda text: print(f"palpate record: warning: {text}", file=sys.stderr, flush=True)), stop)
    result = session.last_recording
    if end.reason == "interrupted" and (result is None or not result.created):
        print(f"palpate record: interrupted before a frame arrived from {where}; nothing recorded",
              file=sys.stderr)
        return 130
    if end.error is not None and (result is None or not result.created):
        print(f"palpate record: error: {end.error}; nothing recorded", file=sys.stderr)
        return 2
    if end.error is not None:
        print(f"palpate record: error: {end.error}; the {result.frames} frames before it are in "
              f"{result.path}", file=sys.stderr)
        return 2
    if not result.created:
        print(f"palpate record: error: {where}: no frames arrived; nothing recorded", file=sys.stderr)
        return 2
    if end.markers_not_reached:
        print(f"palpate record: warning: the recording ended before --marker-at "
              f"{', '.join(f'{s:g}={t}' for s, t in end.markers_not_reached)}", file=sys.stderr)
    counted = (f", {session.alerts_raised} alerts raised and {session.alerts_cleared} cleared"
               if session.pipeline is not None
               else "; no alerts (the sensor is not the device file's device)")
    print(f"palpate record: wrote {result.frames} frames ({result.duration_s:.3f} s) from "
          f"{where} to {result.path}{counted}{pose_summary(session)}")
    return 0
