"""``palpate stream``: run a source through the pipeline headless and publish it on LSL."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from app.commands._common import finite_arg, pose_args, taxel_arg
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
            "LSL has no authentication: anyone on the network can read these streams. The same "
            "session as the window and `palpate record`. Stops after --duration seconds from the "
            "first frame, at the end of a log, or on Ctrl-C / SIGTERM / SIGHUP; a source that "
            "delivers nothing for 10 s is an error naming what it waited for."),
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
    pose_args(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._common import stop_writing_on_signal

    with stop_writing_on_signal() as stop:
        return _run(args, stop)


def _run(args, stop) -> int:
    from app.headless import HeadlessOptions, attach_pose, open_session, run_headless
    from app.lsl_publish import NOT_PROTECTED

    backend, opened, session = open_session(args.source, args.device_file, args.calibration,
                                            label=args.source)
    source = opened.source
    attach_pose(session, args.pose, args.jaw_from_pose,
                lambda line: print(f"palpate stream: {line}", file=sys.stderr, flush=True))
    publisher = backend.make_publisher(session, raw=args.raw, linger_s=LINGER_S)
    end = None
    t_start = time.monotonic()
    try:
        _select(session, args.select)
        session.start_publishing(publisher)
        print(f"palpate stream: publishing {args.source} on LSL as {', '.join(publisher.stream_names)}"
              f" ({NOT_PROTECTED})", file=sys.stderr, flush=True)
        if opened.replay is not None:  # a log: played once an inlet listens
            pipeline = opened.files.pipeline()
            publisher.prepare(source.info, pipeline.device.sample_rate_hz / pipeline.hop_frames)
            wait = LOG_WAIT_FOR_INLET_S if args.wait_for_inlet is None else args.wait_for_inlet
            if wait > 0 and not publisher.wait_for_inlet(wait):
                print(f"palpate stream: no inlet on palpate-map after {wait:g} s; playing the log "
                      "anyway", file=sys.stderr, flush=True)

        def on_state(state, _reason) -> None:
            print(f"palpate stream: {args.source}: {state.value}", file=sys.stderr, flush=True)
            if state.is_live and session.selected is None:
                _select(session, args.select)  # now that the array is known

        def on_warning(text: str) -> None:
            print(f"palpate stream: warning: {text}; publishing its frames without maps",
                  file=sys.stderr, flush=True)

        markers = [e for e in source.events if e.kind == "marker"] if opened.replay is not None else []
        end = run_headless(session, HeadlessOptions(
            duration_s=args.duration, replayed_markers=markers, on_state=on_state,
            on_warning=on_warning, describe=args.source,
            on_sensor_warning=lambda text: print(f"palpate stream: warning: {text}", file=sys.stderr, flush=True)),
            stop)
    finally:
        session.stop()  # (already stopped after a run: idempotent) the outlets go after the linger
    s = publisher.samples
    summary = {"source": args.source, "streams": publisher.stream_names,
               "maps": s["palpate-map"], "frames": session.frames_read,
               "frames_published": s["palpate-frames"], "dropped": source.stats.dropped,
               "events": s["palpate-events"], "duration_s": round(end.elapsed_s, 3),
               "wall_s": round(time.monotonic() - t_start, 3), "state": session.state.value}
    if args.json:
        print(json.dumps(summary))
    else:
        raw = f", {s['palpate-frames']} raw frames" if args.raw else ""
        print(f"palpate stream: published {summary['maps']} maps{raw} and {summary['events']} events "
              f"from {args.source} in {summary['duration_s']:.1f} s")
    if end.error:
        print(f"palpate stream: error: {end.error}", file=sys.stderr)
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
