"""Every array shape over a real pty at 1 kHz: what arrives, what is lost, and the reader's CPU.

Run: ``python -m benchmarks.run link`` (``--seconds S``, ``--shapes 1x1,16x8,...``).

For each shape the emulator streams from its own process (a real device is
outside ours) and a ``SerialSource`` in this process reads it for S seconds
after the first HELLO. Printed per shape: the frames delivered, corrupt and
dropped packets, the whole packets the emulator's transmit FIFO lost (none
unless the reader falls behind), frames skipped before the first HELLO, and
the source worker's CPU share against a baseline run side by side: a bare
thread reading the same stream with ``os.read`` and nothing else. Then 64x64
again beside a thread that runs Python most of the time (as the window's does),
at the interpreter's default switch interval and at the one ``SerialSource``
sets (``READER_SWITCH_INTERVAL_S``): what the reader loses waiting for the GIL,
and what the busy thread gets done at each. Then the time ``palpate emulate
--tissue`` takes to create its link, against the time the same interpreter
takes to import numpy and exit.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.emulator import Emulator, SyntheticGenerator, default_info  # noqa: E402
from devices.serial_source import READER_SWITCH_INTERVAL_S, SerialSource  # noqa: E402
from devices.types import SourceState  # noqa: E402

SHAPES = ((1, 1), (16, 8), (24, 24), (32, 32), (64, 64))
ROOT = Path(__file__).resolve().parents[1]


def _emulate(link: str, rows: int, cols: int, ready, stop, report) -> None:
    emu = Emulator(link, SyntheticGenerator(default_info(rows, cols, 1000.0)))
    emu.start()
    ready.set()
    stop.wait(120)
    emu.stop()
    report.put((emu.frames_sent, emu.packets_dropped, None if emu.error is None else str(emu.error)))


def _bare_reader_cpu(link: str, seconds: float) -> tuple[float, int]:
    """CPU share of a thread that only reads the stream (select + os.read), and the bytes it got."""
    fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    out = {}

    def reader():
        cpu0, t0, got = time.thread_time(), time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            if select.select([fd], [], [], 0.025)[0]:
                try:
                    got += len(os.read(fd, 65536))
                except BlockingIOError:
                    pass
        out["cpu"] = (time.thread_time() - cpu0) / (time.monotonic() - t0)
        out["bytes"] = got

    t = threading.Thread(target=reader)
    t.start()
    t.join()
    os.close(fd)
    return out["cpu"], out["bytes"]


def bench_shape(rows: int, cols: int, seconds: float) -> None:
    link = f"/tmp/palpate-bench-link-{os.getpid()}-{rows}x{cols}"
    ctx = mp.get_context("fork")
    ready, stop, report = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(target=_emulate, args=(link, rows, cols, ready, stop, report), daemon=True)
    proc.start()
    try:
        ready.wait(30)
        base_cpu, base_bytes = _bare_reader_cpu(link, min(seconds, 3.0))
        src = SerialSource(link)
        src.start()
        deadline = time.monotonic() + 5
        while src.state is not SourceState.STREAMING and time.monotonic() < deadline:
            src.read(0.05)
        start = src.stats
        cpu0, t0 = src.worker_cpu_s, time.monotonic()
        frames = 0
        while time.monotonic() - t0 < seconds:
            block = src.read(timeout=1 / 60)  # a consumer that polls as the window does
            frames += 0 if block is None else len(block)
        cpu = (src.worker_cpu_s - cpu0) / (time.monotonic() - t0)
        end = src.stats
        src.stop()
    finally:
        stop.set()
        proc.join(15)
    sent, fifo_lost, error = report.get(timeout=10)
    print(f"link {rows}x{cols} @ 1 kHz: {frames} frames in {seconds:g} s, corrupt {end.corrupt - start.corrupt}, "
          f"dropped {end.dropped - start.dropped}, emulator FIFO lost {fifo_lost} packets, skipped "
          f"before the first HELLO {end.skipped_before_hello}; source CPU {cpu * 100:.1f} % of a core "
          f"(ratio {cpu / max(base_cpu, 1e-9):.1f} vs a bare os.read reader: {base_cpu * 100:.1f} %, "
          f"{base_bytes / min(seconds, 3.0) / 1e6:.1f} MB/s){'; emulator error: ' + error if error else ''}",
          flush=True)


def _beside_busy_thread(link: str, seconds: float, interval_s: float, busy_s: float, idle_s: float):
    """(frames, dropped, corrupt, the busy loop's iterations) of a source read while this thread runs Python."""
    src = SerialSource(link)
    src.start()
    sys.setswitchinterval(interval_s)  # after start(), which lowers it
    deadline = time.monotonic() + 5
    while src.state is not SourceState.STREAMING and time.monotonic() < deadline:
        src.read(0.05)
    time.sleep(0.5)
    src.read()
    start, t0, frames, work = src.stats, time.monotonic(), 0, 0
    while time.monotonic() - t0 < seconds:
        a = time.perf_counter()
        while time.perf_counter() - a < busy_s:  # pure Python: holds the GIL but for the switch interval
            work += 1
        block = src.read()
        frames += 0 if block is None else len(block)
        time.sleep(idle_s)
    end = src.stats
    src.stop()
    return frames, end.dropped - start.dropped, end.corrupt - start.corrupt, work


def bench_busy(seconds: float, rows: int = 64, cols: int = 64, busy_s: float = 0.020, idle_s: float = 0.005) -> None:
    """The reader beside a busy Python thread: default switch interval (baseline) against the source's."""
    link = f"/tmp/palpate-bench-link-{os.getpid()}-busy"
    ctx = mp.get_context("fork")
    ready, stop, report = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(target=_emulate, args=(link, rows, cols, ready, stop, report), daemon=True)
    proc.start()
    default_s = 0.005
    runs = {}
    try:
        ready.wait(30)
        for interval_s in (default_s, READER_SWITCH_INTERVAL_S, default_s, READER_SWITCH_INTERVAL_S):
            got = _beside_busy_thread(link, seconds / 2, interval_s, busy_s, idle_s)
            runs[interval_s] = [a + b for a, b in zip(runs.get(interval_s, (0, 0, 0, 0)), got, strict=True)]
    finally:
        sys.setswitchinterval(READER_SWITCH_INTERVAL_S)
        stop.set()
        proc.join(15)
    (f0, d0, c0, w0), (f1, d1, c1, w1) = runs[default_s], runs[READER_SWITCH_INTERVAL_S]
    duty = busy_s / (busy_s + idle_s)
    print(f"link {rows}x{cols} beside a thread {duty * 100:.0f} % busy in Python, {seconds:g} s each: switch interval "
          f"{READER_SWITCH_INTERVAL_S * 1e3:g} ms: {f1} frames, dropped {d1}, corrupt {c1}; baseline at the "
          f"interpreter's {default_s * 1e3:g} ms: {f0} frames, dropped {d0}, corrupt {c0} (frames ratio "
          f"{f1 / max(f0, 1):.2f}; the busy thread's work ratio {w1 / max(w0, 1):.2f})", flush=True)


def bench_link_time() -> None:
    """``palpate emulate --tissue`` to its link existing, against ``python -c 'import numpy'``."""
    link = Path(f"/tmp/palpate-bench-link-{os.getpid()}-tissue")
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import numpy"], check=True)
    base = time.monotonic() - t0
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", str(link),
                             "--tissue", "liver-with-tumour", "--duration", "20"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        while not link.is_symlink() and time.monotonic() - t0 < 20:
            time.sleep(0.005)
        made = time.monotonic() - t0
        src = SerialSource(str(link))
        src.start()
        while src.state is not SourceState.STREAMING and time.monotonic() - t0 < 30:
            src.read(0.05)
        streaming = time.monotonic() - t0
        src.stop()
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"emulate --tissue: link after {made * 1000:.0f} ms (ratio {made / base:.2f} vs python "
          f"importing numpy: {base * 1000:.0f} ms), streaming after {streaming * 1000:.0f} ms",
          flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--shapes", default=",".join(f"{r}x{c}" for r, c in SHAPES))
    parser.add_argument("--no-busy", dest="busy", action="store_false",
                        help="leave out 64x64 beside a busy Python thread")
    args = parser.parse_args(argv if argv is not None else [])
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.split("x"))
        bench_shape(rows, cols, args.seconds)
    if args.busy:
        bench_busy(args.seconds)
    bench_link_time()


if __name__ == "__main__":
    main(sys.argv[1:])
