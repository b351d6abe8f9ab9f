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
        help="record a serial sensor into a log (.mcap)",
        description=(
            "Record the frames, state changes and STATUS packets of a protocol-v1 sensor on "
            "--port into a Palpate log (MCAP), with the device file and calibration embedded. "
            "Stops after --duration seconds of recording, or on Ctrl-C / SIGTERM; the log is "
            "flushed every 0.1 s, so even a crash keeps all but the last moments."
        ),
    )
    p.add_argument("--port", required=True, metavar="PATH", help="serial port of the sensor (or an emulator's link)")
    p.add_argument("--out", default=None, metavar="LOG",
                   help="log to write (default: a dated file in the user's data directory)")
    p.add_argument("--duration", type=duration_arg, default=None, metavar="S",
                   help="seconds to record from the first frame (default: until Ctrl-C)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="device file to embed (default: the shipped default device)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration file to embed (default: the shipped calibration)")
    metadata_args(p)
    p.add_argument("--baudrate", type=int, default=None, metavar="BAUD", help=argparse.SUPPRESS)
    p.set_defaults(handler=run)


def _attachments(device_file: str | None, calibration: str | None):
    """The files to embed, checked: ({name: (media type, bytes)}, the DeviceConfig)."""
    from pathlib import Path

    from devices.errors import FileFormatError
    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT
    from feedback.calibration import default_calibration_path, load_calibration
    from feedback.device_config import DEFAULT_DEVICE, load_device_config

    out = {}
    checked = {}
    for name, given, default, check in (
        (DEVICE_ATTACHMENT, device_file, DEFAULT_DEVICE, load_device_config),
        (CALIBRATION_ATTACHMENT, calibration, default_calibration_path(), load_calibration),
    ):
        path = Path(given) if given is not None else Path(default)
        checked[name] = check(path)  # a log must not embed a file Palpate cannot read back
        try:
            out[name] = ("application/toml", path.read_bytes())
        except OSError as exc:
            raise FileFormatError(f"{path}: cannot be read ({exc.strerror})") from None
    return out, checked[DEVICE_ATTACHMENT]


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
    from app.library import index_written_log
    from app.library.entry import SESSION_EVENT, session_event_data
    from devices.errors import DeviceError
    from devices.log import Recorder
    from devices.outpath import check_output_path
    from devices.serial_source import SerialSource

    if args.out is not None:
        check_output_path(args.out, "--out")
    attachments, device = _attachments(args.device_file, args.calibration)
    kwargs = {} if args.baudrate is None else {"baudrate": args.baudrate}
    source = SerialSource(args.port, **kwargs)
    recorder = Recorder(args.out, label="palpate-record", source_name=f"serial:{args.port}",
                        attachments=attachments)
    session = session_event_data(args.trial, args.operator, args.note)
    stop_reason = ["duration reached"]

    def on_term(signum, frame):  # noqa: ARG001 - signal API
        stop_reason[0] = "terminated"
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    source.start()
    try:
        recorder.start(source)
        if session:
            recorder.log_event(SESSION_EVENT, "session metadata", **session)
        t_start = time.monotonic()
        first_frame_at = None
        while True:
            time.sleep(0.05)
            if recorder.error is not None:
                break
            now = time.monotonic()
            if first_frame_at is None:
                if recorder.frames:
                    first_frame_at = now
                    warning = _device_file_warning(device, source.info, args.device_file)
                    if warning:
                        print(warning, file=sys.stderr, flush=True)
                elif now - t_start > FIRST_FRAME_TIMEOUT_S:
                    raise DeviceError(f"{args.port}: no frames in {FIRST_FRAME_TIMEOUT_S:g} s "
                                      f"(state {source.state.value}); nothing recorded")
            elif args.duration is not None and now - first_frame_at >= args.duration:
                break
    except KeyboardInterrupt:
        if stop_reason[0] == "duration reached":
            stop_reason[0] = "interrupted"
    finally:
        signal.signal(signal.SIGTERM, previous)
        result = recorder.stop(reason=stop_reason[0])
        source.stop()
    if result.created:  # also a log cut short by a write error: what it holds is indexed
        index_written_log(result.path, prog="palpate record", **session)
    if result.error is not None:
        print(f"palpate record: error: {result.error}", file=sys.stderr)
        return 2
    if not result.created:
        print(f"palpate record: error: {args.port}: no frames arrived; nothing recorded",
              file=sys.stderr)
        return 2
    print(f"palpate record: wrote {result.frames} frames ({result.duration_s:.3f} s) from "
          f"{args.port} to {result.path}")
    return 0
