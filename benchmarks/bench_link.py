"""Every array shape over a real pty at 1 kHz: what arrives, what is lost, and the reader's CPU.

Run: ``python -m benchmarks.run link`` (``--seconds S``, ``--shapes 1x1,16x8,...``).

For each shape the emulator streams from its own process (a real device is
outside ours) and a ``SerialSource`` in this process reads it for S seconds
after the first HELLO. Printed per shape: the frames delivered, corrupt and
dropped packets, the whole packets the emulator's transmit FIFO lost (none
unless the reader falls behind), frames skipped before the first HELLO, and
the source worker's CPU share against a baseline run side by side: a bare
thread reading the same stream with ``os.read`` and nothing else. Then the
time ``palpate emulate --tissue`` takes to create its link, against the time
the same interpreter takes to import numpy and exit.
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
from devices.serial_source import SerialSource  # noqa: E402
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
    args = parser.parse_args(argv if argv is not None else [])
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.split("x"))
        bench_shape(rows, cols, args.seconds)
    bench_link_time()


if __name__ == "__main__":
    main(sys.argv[1:])
