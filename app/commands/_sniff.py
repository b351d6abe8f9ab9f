"""``palpate probe --sniff``: read a port raw for a few seconds and print a proposed ``[wire]`` section."""

from __future__ import annotations

import sys
import time

DEFAULT_SNIFF_BAUDRATE = 115200
MAX_SNIFF_BYTES = 4 << 20  # a few seconds of the fastest board (16 MB/s for 64 x 64 v1 would be more than enough)


def sniff_port(args) -> int:
    """Read ``args.port`` for ``args.duration`` s, propose a section (stdout) and say what was seen (stderr)."""
    import serial

    from devices.errors import DeviceError
    from devices.sniff import propose
    from devices.threaded_source import short_reason

    baud = args.baudrate or DEFAULT_SNIFF_BAUDRATE
    try:
        port = serial.Serial(args.port, baudrate=baud, timeout=0.05, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"serial port {args.port}: cannot open ({short_reason(exc)})") from None
    chunks, arrivals = [], []
    total = 0
    try:
        deadline = time.monotonic() + args.duration
        while time.monotonic() < deadline and total < MAX_SNIFF_BYTES:
            try:
                data = port.read(max(1, min(65536, port.in_waiting or 1)))
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"serial port {args.port}: {short_reason(exc)}") from None
            if data:
                chunks.append(data)
                arrivals.append((time.monotonic(), len(data)))
                total += len(data)
    finally:
        port.close()
    data = b"".join(chunks)
    seen = f"palpate probe --sniff: {args.port}: {len(data)} bytes in {args.duration:g} s at {baud} baud"
    if not data:
        print(f"{seen}: nothing arrived (is the board sending? at this baud rate?)", file=sys.stderr)
        return 1
    proposal = propose(data, arrivals)
    if proposal is None:
        print(f"{seen}: no lines of numbers and no repeating frame found; first bytes {data[:32].hex(' ')}",
              file=sys.stderr)
        return 1
    print(seen, file=sys.stderr)
    if proposal.format != "palpate-v1":
        proposal.keys["baudrate"] = baud
    print(f"# palpate probe --sniff {args.port}, {args.duration:g} s, {len(data)} bytes")
    print(proposal.toml(), end="")
    return 0
