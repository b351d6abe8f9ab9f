"""``palpate stream``: run a source through the pipeline headless and publish it on LSL."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from app.commands._common import finite_arg, taxel_arg
from app.commands._logtools import duration_arg

LOG_WAIT_FOR_INLET_S = 10.0
LINGER_S = 0.5  # outlets stay up this long after the last sample, so inlets receive it


def register(sub) -> None:
    p = sub.add_parser(
        "stream",
        help="publish a source's maps, force and events (and raw frames) on Lab Streaming Layer",
        description=(
            "Run a source through the feedback pipeline without a window and publish on Lab "
            "Streaming Layer (docs/lsl.md): palpate-map (TactileMap, kPa per taxel), palpate-force "
            "(Force: grasp force N, selected taxel's force ratio), palpate-events (Markers: JSON "
            "per alert edge and marker) and, with --raw, palpate-frames (PVDF: int16 counts). "
            "LSL has no authentication: anyone on the network can read these streams. Stops "
            "after --duration seconds from the first frame, at the end of a log, or on Ctrl-C / "
            "SIGTERM."),
    )
    p.add_argument("--source", required=True, metavar="SPEC",
                   help="sim:NAME|FILE, serial:PATH, log:FILE or lsl:NAME")
    p.add_argument("--duration", type=duration_arg, default=None, metavar="S",
                   help="seconds to publish from the first frame (default: until the source ends "
                        "or Ctrl-C)")
    p.add_argument("--raw", action="store_true", help="also publish the raw frames (palpate-frames)")
    p.add_argument("--select", type=taxel_arg, default=None, metavar="ROW,COL",
                   help="taxel whose force ratio palpate-force carries (default: none, NaN)")
    p.add_argument("--wait-for-inlet", type=finite_arg(0.0, 3600.0, what="s"), default=None, metavar="S",
                   help=f"before playing a log, wait up to S seconds for an inlet on palpate-map "
                        f"(default {LOG_WAIT_FOR_INLET_S:g} for log:, no wait for live sources)")
    p.add_argument("--device-file", type=Path, default=None, metavar="FILE",
                   help="device file for the pipeline (default: the shipped one; a log uses its own); a serial "
                        "board is read as its [wire] section says, an LSL stream without desc/palpate as it "
                        "describes")
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="calibration file (default: the shipped one; a log uses its own)")
    p.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    p.set_defaults(handler=run)


def _log_pipeline(replay):
    """The log's own pipeline (its embedded device file and calibration), checked now."""
    from sim.analysis import pipeline_for_recording

    rec = replay.recording
    pipeline, sources = pipeline_for_recording(rec)
    made = [pipeline]

    def factory(info):
        return made.pop() if made else pipeline_for_recording(rec)[0]

    name = (f"{rec.path.name} (embedded calibration_file)" if sources["calibration"] == "embedded"
            else "default.toml (shipped; the log has none)")
    return factory, pipeline, name


def run(args) -> int:
    from app.backend import Backend
    from app.choices import SourceKind, parse_source_spec
    from app.commands._common import stop_on_signal
    from app.lsl_publish import NOT_PROTECTED, LslPublisher
    from app.session import Session

    kind, target = parse_source_spec(args.source)
    if kind is SourceKind.LOG and (args.device_file or args.calibration):
        raise ValueError("--device-file and --calibration do not apply to log: (a log uses "
                         "the files embedded in it)")
    backend = Backend(device_file=args.device_file, calibration=args.calibration)
    opened = backend.open(args.source)
    source = opened.source
    if kind is SourceKind.LOG:
        factory, pipeline, calibration_name = _log_pipeline(source)
    else:
        factory, pipeline, calibration_name = backend.make_pipeline, None, backend.calibration_name()
    session = Session(source, factory, label=opened.label)
    publisher = LslPublisher(raw=args.raw, calibration_name=calibration_name,
                             source_label=args.source)
    try:
        _select(session, args.select)
        session.start_publishing(publisher)
        print(f"palpate stream: publishing {args.source} on LSL as {', '.join(publisher.stream_names)}"
              f" ({NOT_PROTECTED})", file=sys.stderr, flush=True)
        if pipeline is not None:
            publisher.prepare(source.info, pipeline.device.sample_rate_hz / pipeline.hop_frames)
            wait = LOG_WAIT_FOR_INLET_S if args.wait_for_inlet is None else args.wait_for_inlet
            if wait > 0 and not publisher.wait_for_inlet(wait):
                print(f"palpate stream: no inlet on palpate-map after {wait:g} s; playing the log "
                      "anyway", file=sys.stderr, flush=True)
        with stop_on_signal() as stop:
            t_start = _loop(session, source, kind is SourceKind.LOG, args, stop)
    finally:
        if publisher.samples["palpate-map"] or publisher.samples["palpate-frames"]:
            time.sleep(LINGER_S)
        session.stop()
    s = publisher.samples
    summary = {"source": args.source, "streams": publisher.stream_names,
               "maps": s["palpate-map"], "frames": source.stats.frames,
               "frames_published": s["palpate-frames"], "events": s["palpate-events"],
               "duration_s": round(time.monotonic() - t_start, 3), "state": session.state.value}
    if args.json:
        print(json.dumps(summary))
    else:
        raw = f", {s['palpate-frames']} raw frames" if args.raw else ""
        print(f"palpate stream: published {summary['maps']} maps{raw} and {summary['events']} events "
              f"from {args.source} in {summary['duration_s']:.1f} s")
    if session.error:
        print(f"palpate stream: error: {session.error}", file=sys.stderr)
        return 2
    return 0


def _select(session, taxel) -> None:
    """``--select``, checked against the array once it is known."""
    if taxel is None:
        return
    try:
        session.select(taxel)
    except ValueError as exc:
        raise ValueError(f"--select {taxel[0]},{taxel[1]}: {exc}") from None


def _loop(session, source, is_log: bool, args, stop) -> float:
    """Poll until the duration, the end of a log, a signal or an error; returns the start time."""
    from devices.types import SourceState

    session.start()
    t_start = time.monotonic()
    first_frame_at = None
    state = None
    markers = [e for e in source.events if e.kind == "marker"] if is_log else []  # a ReplaySource's
    while not stop.is_set():
        session.poll(timeout=0.05)
        if session.error:
            break
        if source.error is not None:  # a source that gave up (a refused LSL stream)
            from devices.errors import DeviceError
            raise DeviceError(source.error)
        if session.state is not state:
            state = session.state
            print(f"palpate stream: {args.source}: {state.value}", file=sys.stderr, flush=True)
        while markers and source.position_s >= markers[0].time_s:  # a log's markers as it passes them
            e = markers.pop(0)
            session.publisher.marker(e.text, log_time_s=float(e.time_s))
        now = time.monotonic()
        if first_frame_at is None and source.stats.frames:
            first_frame_at = now
            _select(session, args.select)  # now that the array is known
        if args.duration is not None and first_frame_at is not None \
                and now - first_frame_at >= args.duration:
            break
        if is_log and state is SourceState.STOPPED:
            break
    return t_start
