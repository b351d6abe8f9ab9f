"""``palpate probe``: is my sensor OK? Connect headless, listen, report."""

from __future__ import annotations

import json
import time

from app.commands._common import finite_arg

EXIT_NOT_STREAMING = 1
_duration = finite_arg(0.0, 3600.0, lo_open=True, what="s")


def register(sub) -> None:
    p = sub.add_parser(
        "probe",
        help="connect to a sensor headless and report what it sends",
        description=(
            "Open --port, listen for --duration seconds and report the device description, the "
            "frame rate, counts of frames, corrupt packets, dropped packets (lost on the link), "
            "reconnects, frames skipped before the device's first HELLO (not a loss), and "
            "every state change with its time. Exit 0 if the device is streaming at the end, 1 "
            "if it is not, 2 if the port cannot be opened."
        ),
    )
    p.add_argument("--port", required=True, metavar="PATH", help="serial port or emulator link")
    p.add_argument("--duration", type=_duration, default=3.0, metavar="S", help="listen for S seconds (default 3)")
    p.add_argument("--json", action="store_true", help="print JSON (keys in docs/cli.md)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from devices.serial_source import SerialSource
    from devices.types import SourceState

    source = SerialSource(args.port)
    t0 = time.monotonic()
    source.start()
    first_s = last_s = None
    frames = 0
    changes, statuses = [], []
    try:
        deadline = t0 + args.duration
        while (remaining := deadline - time.monotonic()) > 0:
            block = source.read(timeout=min(0.1, remaining))
            if block is not None:
                frames += len(block)
                first_s = block.host_time_s[0] if first_s is None else first_s
                last_s = block.host_time_s[-1]
        final_state = source.state
        changes += source.state_changes()
        statuses += source.status_messages()
        info, stats = source.info, source.stats
    finally:
        source.stop()
    elapsed_s = time.monotonic() - t0
    rate_hz = (frames - 1) / (last_s - first_s) if frames > 1 and last_s > first_s else 0.0
    ok = final_state is SourceState.STREAMING and frames > 0
    report = {
        "port": args.port,
        "duration_s": round(elapsed_s, 3),
        "ok": ok,
        "state": final_state.value,
        "device": None if info is None else {
            "rows": info.rows, "cols": info.cols, "channels": info.channels,
            "sample_rate_hz": info.sample_rate_hz, "volts_per_count": list(info.volts_per_count),
            "pitch_mm": info.pitch_mm, "device_id": info.device_id,
        },
        "frame_rate_hz": round(rate_hz, 2),
        "frames": frames,
        "corrupt": stats.corrupt,
        "dropped": stats.dropped,
        "skipped_before_hello": stats.skipped_before_hello,
        "reconnects": stats.reconnects,
        "state_changes": [
            {"t_s": round(c.host_time_s - t0, 4), "state": c.state.value, "reason": c.reason} for c in changes
        ],
        "status_messages": [
            {"t_s": round(m.host_time_s - t0, 4), "code": m.code, "text": m.text,
             "device_time_us": m.device_time_us} for m in statuses
        ],
    }
    if args.json:
        print(json.dumps(report))
    else:
        _print_report(report)
    return 0 if ok else EXIT_NOT_STREAMING


def _print_report(r: dict) -> None:
    d = r["device"]
    print(f"port {r['port']}: {'OK, streaming' if r['ok'] else 'NOT streaming (' + r['state'] + ')'}")
    if d is None:
        print("device: no HELLO received")
    else:
        print(f"device: {d['device_id'] or '(no id)'}, {d['rows']}x{d['cols']} taxels, "
              f"{d['sample_rate_hz']:g} Hz, pitch {d['pitch_mm']:g} mm, "
              f"volts/count {d['volts_per_count'][0]:.4g} / {d['volts_per_count'][1]:.4g}")
    print(f"frames {r['frames']} in {r['duration_s']:.2f} s ({r['frame_rate_hz']:g} Hz); "
          f"corrupt {r['corrupt']}, dropped {r['dropped']}, reconnects {r['reconnects']}; "
          f"skipped before the first HELLO {r['skipped_before_hello']}")
    for c in r["state_changes"]:
        print(f"  {c['t_s']:8.3f} s  {c['state']:<12} {c['reason']}")
    for m in r["status_messages"]:
        print(f"  {m['t_s']:8.3f} s  STATUS {m['code']}: {m['text']}")
