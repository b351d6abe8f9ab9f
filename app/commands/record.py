"""``palpate record``: record a serial sensor into a Palpate log (MCAP)."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from app.commands._logtools import duration_arg, metadata_args

FIRST_FRAME_TIMEOUT_S = 10.0


def register(sub) -> None:
    p = sub.add_parser(
        "record",
        help="record a sensor (serial port, LSL stream, simulator) into a log (.mcap)",
        description=(
            "Record the frames, state changes and STATUS packets of a sensor (--source SPEC, or "
            "--port PATH for serial:PATH) into a Palpate log (MCAP), with the device file and "
            "calibration embedded, "
            "and the alerts the feedback pipeline raises on it as events. Each line on standard "
            "input is a marker with that text; --marker-at adds markers at set times. Stops after "
            "--duration seconds of recording, or on Ctrl-C / SIGTERM; the log is flushed every "
            "0.1 s, so even a crash keeps all but the last moments."
        ),
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--source", metavar="SPEC",
                       help="serial:PATH, lsl:NAME (a PVDF stream, docs/lsl.md), sim:NAME or log:FILE")
    which.add_argument("--port", metavar="PATH",
                       help="serial port of the sensor or an emulator's link (= --source serial:PATH)")
    p.add_argument("--out", default=None, metavar="LOG",
                   help="log to write (default: a dated file in the user's data directory)")
    p.add_argument("--duration", type=duration_arg, default=None, metavar="S",
                   help="seconds to record from the first frame (default: until Ctrl-C)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="device file to embed (default: the shipped default device); a serial board is read "
                        "as its [wire] section says, an LSL stream without desc/palpate as it describes")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration file to embed (default: the shipped calibration)")
    p.add_argument("--marker-at", type=_marker, action="append", default=[], metavar="S=TEXT",
                   help="a marker with TEXT at S seconds from the first frame (repeatable)")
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


def _stdin_markers():
    """A queue that gets each line of standard input (a marker), read on a daemon thread."""
    import queue
    import threading

    lines: queue.SimpleQueue[str] = queue.SimpleQueue()

    def read() -> None:
        try:
            for line in sys.stdin:
                if line.strip():
                    lines.put(line.strip())
        except (OSError, ValueError):  # no usable stdin (closed, not text): no markers from it
            pass

    if sys.stdin is not None:
        threading.Thread(target=read, name="record stdin markers", daemon=True).start()
    return lines


def _attachments(device_file: str | None, calibration: str | None):
    """The files to embed, checked: ({name: (media type, bytes)}, the DeviceConfig)."""
    from pathlib import Path

    from devices.errors import FileFormatError
    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT
    from feedback.calibration import default_calibration_path, load_calibration
    from feedback.device_config import DEFAULT_DEVICE, load_device_config

    out = {}
    checked = {}
    curve = None
    for name, given, default, check in (
        (DEVICE_ATTACHMENT, device_file, DEFAULT_DEVICE, load_device_config),
        (CALIBRATION_ATTACHMENT, calibration, default_calibration_path(), load_calibration),
    ):
        path = Path(given) if given is not None else Path(default)
        checked[name] = check(path)  # a log must not embed a file Palpate cannot read back
        if name == CALIBRATION_ATTACHMENT:
            curve = checked[name]
        try:
            out[name] = ("application/toml", path.read_bytes())
        except OSError as exc:
            raise FileFormatError(f"{path}: cannot be read ({exc.strerror})") from None
    return out, checked[DEVICE_ATTACHMENT], curve


def _device_file_warning(device, info, device_file: str | None) -> str | None:
    """A warning when the sensor is not the device the embedded file describes (analyze would refuse)."""
    if info is None or (info.rows, info.cols, info.sample_rate_hz) == (device.rows, device.cols,
                                                                       device.sample_rate_hz):
        return None
    name = device_file or "the shipped default device file"
    return (f"palpate record: warning: {name} describes {device.rows}x{device.cols} at "
            f"{device.sample_rate_hz:g} Hz, the sensor sends {info.rows}x{info.cols} at "
            f"{info.sample_rate_hz:g} Hz; frames are recorded, but `palpate analyze` needs its "
            "device file: record again with --device-file")


def run(args) -> int:
    import queue

    from app.backend import Backend
    from app.choices import SourceKind, parse_source_spec
    from app.commands._logtools import AlertEvents
    from app.library import index_written_log
    from app.library.entry import SESSION_EVENT, session_event_data
    from devices.errors import DeviceError, InvalidValueError
    from devices.log import Recorder
    from devices.outpath import check_output_path
    from devices.types import SourceState
    from feedback.pipeline import Pipeline

    spec = args.source or f"serial:{args.port}"
    kind, target = parse_source_spec(spec)
    where = target if kind is SourceKind.SERIAL else spec

    if args.out is not None:
        check_output_path(args.out, "--out")
    late = [f"{s:g}={t}" for s, t in args.marker_at if args.duration is not None and s > args.duration]
    if late:
        raise InvalidValueError(f"--marker-at {late[0]}: after the end of the recording (--duration "
                                f"{args.duration:g})")
    attachments, device, curve = _attachments(args.device_file, args.calibration)
    if kind is SourceKind.SERIAL and args.baudrate is not None:
        from devices.serial_source import SerialSource
        source = SerialSource(target, baudrate=args.baudrate)
    else:  # a serial board or an LSL stream is read as its device file says ([wire], its description)
        source = Backend(device_file=args.device_file).open(spec).source
    recorder = Recorder(args.out, label="palpate-record", source_name=spec,
                        attachments=attachments)
    alerts = AlertEvents(Pipeline(device, curve), recorder.log_event)
    scheduled = sorted(args.marker_at)
    typed = _stdin_markers()
    session = session_event_data(args.trial, args.operator, args.note)
    stop_reason = ["duration reached"]

    def on_term(signum, frame):  # noqa: ARG001 - signal API
        stop_reason[0] = "terminated"
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    source.start()
    try:
        recorder.start()  # push mode: this loop reads the sensor, runs the pipeline, hands both over
        if session:
            recorder.log_event(SESSION_EVENT, "session metadata", **session)
        t_start = time.monotonic()
        first_frame_at = None
        warned = False
        while True:
            block = source.read(timeout=0.05)
            if recorder.error is not None:
                break
            if source.error is not None:  # a source that gave up (e.g. a refused LSL stream)
                raise DeviceError(source.error)
            if block is not None and len(block):
                alerts = _write(recorder, alerts, block)
            for change in source.state_changes():
                recorder.log_state(change.state, change.reason)
                if alerts is not None:
                    alerts.state(change.state, change.reason)
            for status in source.status_messages():
                recorder.log_event("status", status.text, code=int(status.code),
                                   device_time_us=int(status.device_time_us))
            now = time.monotonic()
            if first_frame_at is None:
                if block is not None and len(block):
                    first_frame_at = now
                elif now - t_start > FIRST_FRAME_TIMEOUT_S:
                    raise DeviceError(f"{where}: no frames in {FIRST_FRAME_TIMEOUT_S:g} s "
                                      f"(state {source.state.value}); nothing recorded")
                continue
            if not warned:
                warned = True
                warning = _device_file_warning(device, source.info, args.device_file)
                if warning:
                    print(warning, file=sys.stderr, flush=True)
            elapsed = recorder.duration_s
            while scheduled and scheduled[0][0] <= elapsed:
                at_s, text = scheduled.pop(0)
                recorder.log_event("marker", text, t_s=at_s)
            while True:
                try:
                    recorder.mark(typed.get_nowait())
                except queue.Empty:
                    break
            if args.duration is not None and now - first_frame_at >= args.duration:
                break
            if source.state is SourceState.STOPPED and (block is None or not len(block)):
                stop_reason[0] = "source stopped"  # the end of a log
                break
    except KeyboardInterrupt:
        if stop_reason[0] == "duration reached":
            stop_reason[0] = "interrupted"
    finally:
        signal.signal(signal.SIGTERM, previous)
        source.stop()
        # what had arrived when the recording ended is written too: a loop behind the sensor (a
        # loaded machine, a large array) would otherwise leave its queued frames out of the log
        while recorder.error is None and (block := source.read(timeout=0.0)) is not None:
            if len(block):
                alerts = _write(recorder, alerts, block)
        result = recorder.stop(reason=stop_reason[0], stats=source.stats)
    if result.created:  # also a log cut short by a write error: what it holds is indexed
        index_written_log(result.path, prog="palpate record", **session)
    if result.error is not None:
        print(f"palpate record: error: {result.error}", file=sys.stderr)
        return 2
    if not result.created:
        print(f"palpate record: error: {where}: no frames arrived; nothing recorded",
              file=sys.stderr)
        return 2
    if scheduled:
        print(f"palpate record: warning: the recording ended before --marker-at "
              f"{', '.join(f'{s:g}={t}' for s, t in scheduled)}", file=sys.stderr)
    counted = (f", {alerts.raised} alerts raised and {alerts.cleared} cleared" if alerts is not None
               else "; no alerts (the sensor is not the device file's device)")
    print(f"palpate record: wrote {result.frames} frames ({result.duration_s:.3f} s) from "
          f"{where} to {result.path}{counted}")
    return 0


def _write(recorder, alerts, block):
    """Hand ``block`` to the recorder and the alert pipeline; the pipeline (None once the frames are
    not the device file's device: no alerts)."""
    from devices.errors import InvalidValueError

    recorder.submit(block)
    if alerts is not None:
        try:
            alerts.block(block)
        except InvalidValueError:  # not the device the device file describes: no alerts
            return None
    return alerts
