"""The emulator's own CPU against the floor of a loop that only writes pre-encoded frames to a pty.

Run: ``python -m benchmarks.bench_emulator`` (``--seconds S``, ``--repeats N``,
``--shapes 16x8,64x64``, ``--args "--synthetic"`` for other ``palpate emulate`` options).

For each shape and each repeat, interleaved (the machine is shared), two
processes stream 1 kHz over a pty for S seconds while this process drains it
(select + os.read, what every host does):

- the floor: ``python -m benchmarks.bench_emulator --floor``, a loop that wakes
  as often as the emulator sends (``devices.emulator.SEND_PERIOD_S``) and writes the protocol-v1 packets due from a table encoded before
  it starts, and nothing else;
- ``palpate emulate --rows R --cols C`` (the tissue simulator's repeating grasps,
  its default), measured once it says it streams.

Printed per shape: the medians (and min..max) of each one's CPU share of a core
(user + system, from /proc), their ratio, the frames per second that arrived and
the lateness of arrivals (p99 less min over the run: the send jitter plus the
reader's), and the load average. The issue's bars: 64x64 at most 10 % of a
core, 16x8 at most 5 %.
"""

from __future__ import annotations

import argparse
import os
import select
import shlex
import statistics
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_gui import process_cpu_s  # noqa: E402
from devices.emulator import SEND_PERIOD_S  # noqa: E402


def floor_main(link: str, rows: int, cols: int, seconds: float) -> int:
    """Write a table of pre-encoded FRAMEs to a pty at 1 kHz, a wake-up each ``SEND_PERIOD_S``, for ``seconds``."""
    import numpy as np

    from devices.protocol import encode_frames
    from devices.pty_link import PtyLink

    rate = 1000.0
    rng = np.random.default_rng(0)
    table = rng.integers(-3000, 3000, (500, rows, cols, 2)).astype(np.int16)
    packets = encode_frames(table, 0, np.arange(500, dtype=np.uint64) * 1000).split(b"\x00")[:-1]
    packets = [p + b"\x00" for p in packets]
    link_ = PtyLink(link)
    link_.open()
    master = link_.fds[0]
    print("streaming", flush=True)
    start = time.monotonic()
    sent = 0
    pending = bytearray()
    while time.monotonic() - start < seconds:
        woke_s = time.monotonic()
        due = int((woke_s - start) * rate) + 1
        while sent < due:
            pending += packets[sent % len(packets)]
            sent += 1
        while pending:
            try:
                n = os.write(master, pending)
            except BlockingIOError:
                select.select([], [master], [], SEND_PERIOD_S)
                continue
            del pending[:n]
        time.sleep(max(0.0, woke_s + SEND_PERIOD_S - time.monotonic()))
    link_.close()
    return 0


class Drain:
    """Read a pty as a host does, counting FRAME packets and how late each read's frames arrive."""

    def __init__(self, link: str) -> None:
        self.fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.frames = 0
        self.lateness_s: list[float] = []
        self.measuring = False
        self.t0 = 0.0
        self._stop = threading.Event()
        self._carry = b""
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def start_measuring(self) -> None:
        self.frames = 0
        self.lateness_s = []
        self.t0 = time.monotonic()
        self.measuring = True

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.fd], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(self.fd, 1 << 16)
            except (BlockingIOError, OSError):
                continue
            now = time.monotonic()
            packets = (self._carry + data).split(b"\x00")
            self._carry = packets.pop()
            # a v1 packet's first five encoded bytes: a COBS code, "PT", version, kind (none of them zero)
            frames = sum(1 for p in packets if len(p) > 4 and p[4] == 2)
            if self.measuring and frames:
                self.frames += frames
                self.lateness_s.append(now - self.t0 - self.frames / 1000.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        os.close(self.fd)


def run_one(cmd: list[str], link: str, seconds: float, warm_s: float) -> dict:
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if "streaming" in line:
                break
        else:
            raise RuntimeError(f"{shlex.join(cmd)} did not stream: {proc.stderr.read()[-500:]}")
        drain = Drain(link)
        time.sleep(warm_s)
        c0, t0 = process_cpu_s(proc.pid), time.monotonic()
        drain.start_measuring()
        time.sleep(seconds)
        cpu = (process_cpu_s(proc.pid) - c0) / (time.monotonic() - t0)
        wall = time.monotonic() - drain.t0
        frames, late = drain.frames, sorted(drain.lateness_s)
        drain.close()
    finally:
        proc.terminate()
        proc.wait(10)
    jitter = (late[int(0.99 * (len(late) - 1))] - late[0]) if late else float("nan")
    return {"cpu": cpu, "fps": frames / wall, "jitter_ms": jitter * 1e3}


def _spread(values: list[float], scale: float = 100.0) -> str:
    return f"{statistics.median(values) * scale:.1f} ({min(values) * scale:.1f}..{max(values) * scale:.1f})"


def bench_shape(rows: int, cols: int, seconds: float, repeats: int, extra: list[str]) -> None:
    link = f"/tmp/palpate-bench-emulator-{os.getpid()}-{rows}x{cols}"
    floor_cmd = [sys.executable, "-m", "benchmarks.bench_emulator", "--floor", link, "--shapes", f"{rows}x{cols}",
                 "--seconds", str(seconds + 10)]
    emu_cmd = [sys.executable, "-m", "app", "emulate", "--link", link, "--rows", str(rows), "--cols", str(cols),
               "--rate", "1000", *extra]
    floors, emus = [], []
    for _ in range(repeats):  # interleaved: what the machine's load does, it does to both
        floors.append(run_one(floor_cmd, link, seconds, 1.0))
        emus.append(run_one(emu_cmd, link, seconds, 1.0))
    fc, ec = [r["cpu"] for r in floors], [r["cpu"] for r in emus]
    print(f"emulator {rows}x{cols} @ 1 kHz ({repeats} x {seconds:g} s, interleaved; load {os.getloadavg()[0]:.2f}): "
          f"palpate emulate {' '.join(extra)} {_spread(ec)} % of a core, the floor (pre-encoded writes only) "
          f"{_spread(fc)} %, ratio {statistics.median(ec) / max(statistics.median(fc), 1e-9):.2f}; "
          f"frames/s emulate {_spread([r['fps'] for r in emus], 1.0)}, floor "
          f"{_spread([r['fps'] for r in floors], 1.0)}; arrival jitter (p99 - min) emulate "
          f"{_spread([r['jitter_ms'] for r in emus], 1.0)} ms, floor "
          f"{_spread([r['jitter_ms'] for r in floors], 1.0)} ms", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_emulator", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measured seconds per run (default 10)")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs of each (default 3)")
    ap.add_argument("--shapes", default="16x8,64x64", help="ROWSxCOLS,... (default 16x8,64x64)")
    ap.add_argument("--args", default="", help="more palpate emulate options, quoted (e.g. '--synthetic')")
    ap.add_argument("--floor", metavar="LINK", help=argparse.SUPPRESS)  # the floor's own process
    args = ap.parse_args([] if argv is None else argv)
    shapes = [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",")]
    if args.floor:
        return floor_main(args.floor, *shapes[0], args.seconds)
    with open("/proc/loadavg") as f:
        print(f"load average at start: {f.read().split()[:3]}", flush=True)
    for rows, cols in shapes:
        bench_shape(rows, cols, args.seconds, args.repeats, shlex.split(args.args))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
