"""``palpate igtl``: run a source through the pipeline headless and serve it over OpenIGTLink."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from app.commands._common import finite_arg, int_arg, pose_args
from app.commands._logtools import duration_arg

LOG_WAIT_FOR_CLIENT_S = 10.0
LINGER_S = 2.0  # at the end, clients get what is queued for them within this long


def register(sub) -> None:
    from app.igtl_server import DEFAULT_PORT, LOOPBACK

    p = sub.add_parser(
        "igtl",
        help="serve a source's map, force and events over OpenIGTLink (3D Slicer, PLUS)",
        description=(
            "Run a source through the feedback pipeline without a window and serve it over "
            "OpenIGTLink (docs/igtl.md) to any number of clients: IMAGE PalpateMap (the taxel "
            "grid, float32 kPa, NaN no reading), SENSOR PalpateForce (grasp force, N) and STRING "
            "PalpateEvents (JSON per alert edge and marker), one of each per map. Listens on "
            "loopback unless --host says otherwise; OpenIGTLink has no authentication. Stops after "
            "--duration seconds from the first frame, at the end of a log, or on Ctrl-C / SIGTERM."),
    )
    p.add_argument("--source", required=True, metavar="SPEC",
                   help="sim:NAME|FILE, serial:PATH, log:FILE or lsl:NAME")
    p.add_argument("--port", type=int_arg(0, 65535), default=DEFAULT_PORT, metavar="N",
                   help=f"TCP port to listen on (default {DEFAULT_PORT}, OpenIGTLink's; 0: any free "
                        "port, printed on stderr)")
    p.add_argument("--host", default=LOOPBACK, metavar="H",
                   help=f"address to listen on (default {LOOPBACK}: this machine only; 0.0.0.0: every "
                        "interface, for a Slicer on another machine of a network you trust)")
    p.add_argument("--duration", type=duration_arg, default=None, metavar="S",
                   help="seconds to serve from the first frame (default: until the source ends or Ctrl-C)")
    p.add_argument("--wait-for-client", type=finite_arg(0.0, 3600.0, what="s"), default=None, metavar="S",
                   help=f"before playing a log, wait up to S seconds for a client (default "
                        f"{LOG_WAIT_FOR_CLIENT_S:g} for log:, no wait for live sources)")
    p.add_argument("--device-file", type=Path, default=None, metavar="FILE",
                   help="device file for the pipeline (default: the shipped one; a log uses its own)")
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="calibration file (default: the shipped one; a log uses its own)")
    pose_args(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._common import stop_writing_on_signal

    with stop_writing_on_signal() as stop:  # a signal only stops the loop: the server always closes
        return _run(args, stop)


def _run(args, stop) -> int:
    from app.headless import HeadlessOptions, attach_pose, open_session, run_headless
    from app.igtl_server import NOT_PROTECTED, IgtlServer

    _backend, opened, session = open_session(args.source, args.device_file, args.calibration)
    source = opened.source

    def say(line: str) -> None:
        print(f"palpate igtl: {line}", file=sys.stderr, flush=True)

    attach_pose(session, args.pose, args.jaw_from_pose, say)

    server = IgtlServer(args.host, args.port, source_label=args.source, linger_s=LINGER_S, log=say)
    end = None
    t_start = time.monotonic()
    try:
        session.start_publishing(server)
        say(f"serving {args.source} on {server.address} as IMAGE PalpateMap, SENSOR PalpateForce, "
            f"STRING PalpateEvents ({NOT_PROTECTED})")
        if opened.replay is not None:  # a log: played once a client listens
            wait = LOG_WAIT_FOR_CLIENT_S if args.wait_for_client is None else args.wait_for_client
            if wait > 0 and not server.wait_for_client(wait):
                say(f"no client after {wait:g} s; playing the log anyway")
        markers = [e for e in source.events if e.kind == "marker"] if opened.replay is not None else []
        end = run_headless(session, HeadlessOptions(
            duration_s=args.duration, replayed_markers=markers, describe=args.source,
            on_state=lambda state, _reason: say(f"{args.source}: {state.value}"),
            on_warning=lambda text: say(f"warning: {text}; serving no maps"),
            on_sensor_warning=lambda text: say(f"warning: {text}")), stop)
    finally:
        session.stop()  # (already stopped after a run: idempotent) the server closes after its linger
    st = server.stats
    summary = {"source": args.source, "address": server.address, "maps": st.maps,
               "events": st.events, "frames": source.stats.frames, "connections": st.connections,
               "messages_sent": st.messages_sent, "messages_skipped": st.messages_skipped,
               "dropped_stalled": st.dropped_stalled, "dropped_bad_input": st.dropped_bad_input,
               "duration_s": round(time.monotonic() - t_start, 3), "state": session.state.value}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"palpate igtl: served {st.maps} maps and {st.events} events from {args.source} to "
              f"{st.connections} client(s) in {summary['duration_s']:.1f} s")
    if end is not None and end.error:
        say(f"error: {end.error}")
        return 2
    return 0
