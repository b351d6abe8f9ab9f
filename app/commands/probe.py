"""``palpate probe``: is my sensor OK? Connect headless, listen, report what was parsed and what was not.

With ``--device-file`` the board is read as its ``[wire]`` section says (text
lines, binary frames, protocol v1) and the report says what was parsed and
rejected, the first rejects with where and why; ``--sniff`` reads the port raw
and proposes a ``[wire]`` section (``devices.sniff``).
"""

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
            "before the device's first HELLO (not a loss), and every state change with its time; "
            "what the decoder parsed and rejected (the first rejects, with where and why), frames "
            "that were all zeros and channels stuck at one value. With --device-file the board is "
            "read as the file's [wire] section says (text lines, binary frames or protocol v1). "
            "--sniff reads the port raw for --duration seconds and proposes a [wire] section as TOML "
            "(delimiter, values per line, line rate; or the sync bytes and frame length). "
            "Exit 0 if the device is streaming at the end (--sniff: a section was proposed), 1 if "
            "not, 2 if the port or the device file cannot be opened."
        ),
    )
    p.add_argument("--port", required=True, metavar="PATH", help="serial port or emulator link")
    p.add_argument("--duration", type=_duration, default=3.0, metavar="S", help="listen for S seconds (default 3)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="the board's device file: its [wire] section says how it sends frames "
                        "(default: protocol v1, the board describes itself)")
    p.add_argument("--sniff", action="store_true",
                   help="read the port raw and propose a [wire] section (TOML on standard output)")
    p.add_argument("--baudrate", type=int, default=None, metavar="BAUD",
                   help="baud rate for --sniff (default 115200; the device file's otherwise)")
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
    from devices import device_codec
    from devices.errors import InvalidValueError
    from devices.serial_source import SerialSource
    from devices.types import SourceState

    if args.sniff:
        if args.device_file is not None:
            raise InvalidValueError("--sniff reads the port raw to propose a [wire] section: it takes no "
                                    "--device-file")
        from app.commands._sniff import sniff_port
        return sniff_port(args)
    if args.baudrate is not None:
        raise InvalidValueError("--baudrate is for --sniff; a device file's [wire] section gives the board's")
    wire_name = "palpate-v1"
    if args.device_file is None:
        source = SerialSource(args.port)
    else:
        from feedback.device_config import load_device_config

        device = load_device_config(args.device_file)
        wire_name = device.wire.name
        source = SerialSource.for_wire(args.port, device.wire, device.info)
    import feedback.health  # noqa: F401 - loaded before the port is read: an import while streaming loses frames
    import feedback.pipeline_settings  # noqa: F401

    t0 = time.monotonic()
    source.start()
    rates = FrameRates()
    changes, statuses = [], []
    health, pending, kept = None, [], 0
    try:
        deadline = t0 + args.duration
        while (remaining := deadline - time.monotonic()) > 0:
            block = source.read(timeout=min(0.1, remaining))
            if block is not None:
                rates.add(block.device_time_us, block.host_time_s)
                pending.append(block)  # read after listening: checks while reading would slow the loop
                kept += len(block)
                while kept - len(pending[0]) >= HEALTH_KEEP_S * block.info.sample_rate_hz:
                    kept -= len(pending.pop(0))
        final_state = source.state
        changes += source.state_changes()
        statuses += source.status_messages()
        info, stats, parsed, stuck = source.info, source.stats, source.parse_report(), source.stuck_channels()
    finally:
        source.stop()
    elapsed_s = time.monotonic() - t0
    if pending:
        health = _taxel_health(health, pending)
    frames = rates.frames
    ok = final_state is SourceState.STREAMING and frames > 0
    report = {
        "port": args.port,
        "duration_s": round(elapsed_s, 3),
        "ok": ok,
        "state": final_state.value,
        "device_file": args.device_file,
        "wire": wire_name,
        "device": None if info is None else device_codec.to_json(info),
        "frame_rate_hz": round(rates.arrival_hz, 2),
        "device_rate_hz": round(rates.device_hz, 2),
        "frames": frames,
        "corrupt": stats.corrupt,
        "dropped": stats.dropped,
        "dropped_inferred": stats.dropped_inferred,
        "skipped_before_hello": stats.skipped_before_hello,
        "unread_at_reconnect": stats.unread_at_reconnect,
        "reconnects": stats.reconnects,
        "zero_frames": stats.zero_frames,
        "stuck_channels": len(stuck),
        "stuck": [_channel_name(c, info) for c in stuck[:STUCK_LISTED]],
        "taxel_health": None if health is None else {"hops": health.hops, "at_fault": health.report()},
        "parsed": parsed,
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


STUCK_LISTED = 8


HEALTH_KEEP_S = 10.0  # the health checks read the last 10 s of frames, once the port is closed


def _taxel_health(health, blocks):
    """The signal-only health checks (feedback/health.py) over what the port delivered, fresh for a new device."""
    import numpy as np

    from feedback.health import SignalHealth
    from feedback.pipeline_settings import PipelineSettings

    info = blocks[-1].info  # the device now (a HELLO may have changed it): its frames are read
    if health is None or health.monitor.shape != (info.rows, info.cols) or health.monitor.films != info.films:
        hop = max(1, round(PipelineSettings().hop_s * info.sample_rate_hz))
        health = SignalHealth(info.rows, info.cols, info.films, hop, hop / info.sample_rate_hz)
    same = [b.counts for b in blocks if b.info.shape == info.shape]
    health.add(np.concatenate(same))
    return health


def _channel_name(channel: tuple[int, int, int], info) -> str:
    r, c, f = channel
    return f"r{r}c{c} {info.film_names[f]}"


def _print_report(r: dict) -> None:
    from devices.device_codec import films_text

    d, parsed = r["device"], r["parsed"]
    rejects = parsed["first_rejects"]
    headline = f"port {r['port']}: {'OK, streaming' if r['ok'] else 'NOT streaming (' + r['state'] + ')'}"
    if not r["frames"] and rejects:  # a wrong device file, found out in one line
        headline += f"; nothing parsed: {parsed['rejected']} rejected, the first {rejects[0]}"
    print(headline)
    if d is None:
        print("device: no HELLO received")
    else:
        source = f" (device file {r['device_file']}, {r['wire']} board)" if r["device_file"] else ""
        print(f"device: {d['device_id'] or '(no id)'}, {d['rows']}x{d['cols']} taxels, "
              f"{d['sample_rate_hz']:g} Hz, pitch {d['pitch_mm']:g} mm, {films_text(d)}{source}")
    inferred = f" ({r['dropped_inferred']} inferred from arrival times)" if r["dropped_inferred"] else ""
    print(f"frames {r['frames']} in {r['duration_s']:.2f} s ({r['device_rate_hz']:g} Hz by the device's clock, "
          f"{r['frame_rate_hz']:g} Hz as they arrived); "
          f"corrupt {r['corrupt']}, dropped {r['dropped']}{inferred}, reconnects {r['reconnects']}; "
          f"skipped before the first HELLO {r['skipped_before_hello']}, unread at reconnects "
          f"{r['unread_at_reconnect']}")
    unit = "lines" if "lines" in parsed else "packets"
    total = parsed.get("lines", parsed["packets"] + parsed["rejected"])
    extra = ""
    if parsed.get("lines_without_prefix"):
        extra += (f"; {parsed['lines_without_prefix']} lines without the prefix skipped "
                  f"(the first {parsed['first_line_without_prefix']!r})")
    if parsed.get("header_lines_skipped"):
        extra += f"; {parsed['header_lines_skipped']} header lines skipped"
    if parsed.get("skipped_bytes"):
        extra += f"; {parsed['skipped_bytes']} bytes between frames skipped"
    print(f"parsed {total} {unit} since the last connection: {parsed['frames']} frames, "
          f"{parsed['rejected']} rejected{extra}")
    for text in rejects:
        print(f"  rejected {text}")
    if r["zero_frames"] or r["stuck_channels"]:
        stuck = ", ".join(r["stuck"]) + (" ..." if r["stuck_channels"] > len(r["stuck"]) else "")
        print(f"silent zeros: {r['zero_frames']} frames were all zeros; {r['stuck_channels']} channels stuck "
              f"at one value{': ' + stuck if stuck else ''} (an unplugged ADC, or values read from the wrong "
              "place; an unloaded force sensor with a threshold also reads zeros)")
    health = r["taxel_health"]
    if health is not None and health["at_fault"]:
        named = ", ".join(f"{t['name']} {'+'.join(t['films'])} {t['fault']}" for t in health["at_fault"])
        print(f"taxel health: {len(health['at_fault'])} taxels at fault: {named}")
    elif health is not None:
        print(f"taxel health: no dead, stuck, intermittent or noisy film in {health['hops']} hops"
              + (" (too short to tell: dead after 1 s, noisy after about 2 s)" if health["hops"] < 60 else ""))
    for c in r["state_changes"]:
        print(f"  {c['t_s']:8.3f} s  {c['state']:<12} {c['reason']}")
    for m in r["status_messages"]:
        print(f"  {m['t_s']:8.3f} s  STATUS {m['code']}: {m['text']}")
