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
            "frame rate by the device's own clock and as the frames arrived, counts of frames, "
            "corrupt packets, dropped packets (lost on the link), reconnects, frames skipped "
            "before the device's first HELLO (not a loss), and every state change with its time. "
            "Exit 0 if the device is streaming at the end, 1 if it is not, 2 if the port cannot "
            "be opened."
        ),
    )
    p.add_argument("--port", required=True, metavar="PATH", help="serial port or emulator link")
    p.add_argument("--duration", type=_duration, default=3.0, metavar="S", help="listen for S seconds (default 3)")
    p.add_argument("--json", action="store_true", help="print JSON (keys in docs/cli.md)")
    p.set_defaults(handler=run)


class FrameRates:
    """Frames per second by the device's clock and by the host's arrival times, of the blocks added.

    By the device's clock: the frames over the device time they span, each stream
    on its own (a reconnect or a new HELLO starts the device's time again, and
    the time unplugged is no time of the device's). A link that loses frames
    shows as a rate below the device's nominal one. By arrival: the frames over
    the host time from the first to the last. A stream that starts late and
    catches up (an emulator's first second, a reader that fell behind) arrives
    faster than its device samples, so this alone is no measure of the device.
    """

    def __init__(self) -> None:
        self.frames = 0
        self._streams = 0  # runs of rising device time
        self._device_s = 0.0  # device time spanned within them
        self._last_us: int | None = None
        self._first_host_s = self._last_host_s = 0.0

    def add(self, device_time_us, host_time_s) -> None:
        """A block's frames: their device times (us) and host arrival times (s), in order."""
        import numpy as np  # here, as every command's heavy imports: ``palpate --help`` stays quick

        n = len(device_time_us)
        if n == 0:
            return
        us = np.asarray(device_time_us, dtype=np.int64)
        if self._last_us is None:
            self._streams = 1
            self._first_host_s = float(host_time_s[0])
            steps = np.diff(us)
        else:
            steps = np.diff(us, prepend=self._last_us)
        rising = steps > 0  # a step back (or none): the device's clock started again
        self._device_s += float(steps[rising].sum()) * 1e-6
        self._streams += int(np.count_nonzero(~rising))
        self._last_us = int(us[-1])
        self._last_host_s = float(host_time_s[-1])
        self.frames += n

    @property
    def device_hz(self) -> float:
        """Frames per second of device time, within each stream (0 before two frames of one)."""
        return (self.frames - self._streams) / self._device_s if self._device_s > 0 else 0.0

    @property
    def arrival_hz(self) -> float:
        """Frames per second of host arrival time, first to last frame (0 before two)."""
        span = self._last_host_s - self._first_host_s
        return (self.frames - 1) / span if self.frames > 1 and span > 0 else 0.0


def run(args) -> int:
    from devices.serial_source import SerialSource
    from devices.types import SourceState

    source = SerialSource(args.port)
    t0 = time.monotonic()
    source.start()
    rates = FrameRates()
    changes, statuses = [], []
    try:
        deadline = t0 + args.duration
        while (remaining := deadline - time.monotonic()) > 0:
            block = source.read(timeout=min(0.1, remaining))
            if block is not None:
                rates.add(block.device_time_us, block.host_time_s)
        final_state = source.state
        changes += source.state_changes()
        statuses += source.status_messages()
        info, stats = source.info, source.stats
    finally:
        source.stop()
    elapsed_s = time.monotonic() - t0
    frames = rates.frames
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
        "frame_rate_hz": round(rates.arrival_hz, 2),
        "device_rate_hz": round(rates.device_hz, 2),
        "frames": frames,
        "corrupt": stats.corrupt,
        "dropped": stats.dropped,
        "skipped_before_hello": stats.skipped_before_hello,
        "unread_at_reconnect": stats.unread_at_reconnect,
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
    print(f"frames {r['frames']} in {r['duration_s']:.2f} s ({r['device_rate_hz']:g} Hz by the device's clock, "
          f"{r['frame_rate_hz']:g} Hz as they arrived); "
          f"corrupt {r['corrupt']}, dropped {r['dropped']}, reconnects {r['reconnects']}; "
          f"skipped before the first HELLO {r['skipped_before_hello']}, unread at reconnects "
          f"{r['unread_at_reconnect']}")
    for c in r["state_changes"]:
        print(f"  {c['t_s']:8.3f} s  {c['state']:<12} {c['reason']}")
    for m in r["status_messages"]:
        print(f"  {m['t_s']:8.3f} s  STATUS {m['code']}: {m['text']}")
