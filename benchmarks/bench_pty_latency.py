"""Device timestamp to delivered block over a pty at 1 kHz, and the serial source's CPU share.

Run: ``python -m benchmarks.bench_pty_latency`` (or ``python benchmarks/bench_pty_latency.py``).

The emulator streams 16 x 8 frames at 1 kHz from its own process (as a real device
would be outside ours); CLOCK_MONOTONIC is shared, so a frame's device time plus
the emulator's epoch is when it was due on the wire. Latency is measured to the
moment ``SerialSource.read`` hands the block to the consumer. The baseline, side
by side, is a bare reader thread doing blocking ``os.read`` on the same pty.
CPU share is the worker thread's own CPU time (``time.thread_time``) over wall
time: idle (a silent port), streaming to a GUI-like consumer that polls at 60 Hz,
and streaming to a consumer blocked in ``read`` (woken by every delivery).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.emulator import Emulator, SyntheticGenerator, default_info  # noqa: E402
from devices.protocol import StreamDecoder  # noqa: E402
from devices.serial_source import SerialSource  # noqa: E402
from devices.types import FrameBlock, SourceState  # noqa: E402

MEASURE_S = 4.0


def _emulate(link: str, epochs, stop) -> None:
    # send_period_s=0: every frame goes out when it is due, so latency is the host's alone
    emu = Emulator(link, SyntheticGenerator(default_info(16, 8, 1000.0)), hello_interval_s=0.5, send_period_s=0.0)
    emu.start()
    epochs.put(emu.epoch_monotonic_s)
    stop.wait(60)
    emu.stop()


def _source_latency(link: str, epoch_s: float) -> tuple[np.ndarray, float, float, int]:
    """Latency with a consumer blocked in read(); then CPU with a GUI-like consumer polling at 60 Hz."""
    src = SerialSource(link)
    src.start()
    deadline = time.monotonic() + 5
    while src.state is not SourceState.STREAMING and time.monotonic() < deadline:
        src.read(0.05)
    lat = []
    cpu0, t0 = src.worker_cpu_s, time.monotonic()
    while time.monotonic() - t0 < MEASURE_S:
        block = src.read(timeout=0.1)
        if block is not None:
            now = time.monotonic()
            lat.append(now - (epoch_s + block.device_time_us * 1e-6))
    cpu_blocking = (src.worker_cpu_s - cpu0) / (time.monotonic() - t0)
    cpu0, t0 = src.worker_cpu_s, time.monotonic()
    while time.monotonic() - t0 < MEASURE_S:
        time.sleep(1 / 60)
        src.read(timeout=0.0)
    cpu_polled = (src.worker_cpu_s - cpu0) / (time.monotonic() - t0)
    stats = src.stats
    src.stop()
    return np.concatenate(lat), cpu_blocking, cpu_polled, stats


def _raw_latency(link: str, epoch_s: float) -> np.ndarray:
    fd = os.open(link, os.O_RDONLY | os.O_NOCTTY)
    tty.setraw(fd)
    dec = StreamDecoder()
    lat: list[np.ndarray] = []
    stop_at = time.monotonic() + MEASURE_S + 0.5

    def reader():
        while time.monotonic() < stop_at:
            data = os.read(fd, 65536)
            now = time.monotonic()
            for e in dec.feed(data, now):
                if isinstance(e, FrameBlock):
                    lat.append(now - (epoch_s + e.device_time_us * 1e-6))

    t = threading.Thread(target=reader)
    t.start()
    t.join()
    os.close(fd)
    return np.concatenate(lat[500:])  # skip the first half second


def _idle_cpu_share(seconds: float = 2.0) -> float:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    src = SerialSource(os.ttyname(slave))
    src.start()
    time.sleep(0.3)
    cpu0, t0 = src.worker_cpu_s, time.monotonic()
    time.sleep(seconds)
    share = (src.worker_cpu_s - cpu0) / (time.monotonic() - t0)
    src.stop()
    os.close(master)
    os.close(slave)
    return share


def main() -> None:
    link = f"/tmp/palpate-bench-{os.getpid()}"
    ctx = mp.get_context("fork")
    epochs, stop = ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=_emulate, args=(link, epochs, stop), daemon=True)
    proc.start()
    try:
        epoch_s = epochs.get(timeout=30)
        raw = _raw_latency(link, epoch_s) * 1e3
        lat, cpu_blocking, cpu_polled, frames = _source_latency(link, epoch_s)
        lat *= 1e3
    finally:
        stop.set()
        proc.join(10)
    cpu_idle = _idle_cpu_share()
    p50, p99 = np.percentile(lat, [50, 99])
    r50, r99 = np.percentile(raw, [50, 99])
    print(f"pty_latency_p50_1khz_16x8: {p50:.2f} ms (ratio {p50 / r50:.2f} vs bare os.read reader {r50:.2f} ms)")
    print(f"pty_latency_p99_1khz_16x8: {p99:.2f} ms (ratio {p99 / r99:.2f} vs bare os.read reader {r99:.2f} ms)")
    print(f"serial_source_cpu_streaming_1khz_16x8_gui_poll_60hz: {cpu_polled * 100:.2f} % of a core "
          f"(ratio {cpu_polled / 0.05:.2f} vs the 5 % budget)")
    print(f"serial_source_cpu_streaming_1khz_16x8_blocking_reader: {cpu_blocking * 100:.2f} % of a core "
          f"(ratio {cpu_blocking / 0.05:.2f} vs the 5 % budget; {frames.frames} frames, "
          f"{frames.corrupt} corrupt, {frames.dropped} dropped, {frames.skipped_before_hello} skipped before the first HELLO)")
    print(f"serial_source_cpu_idle: {cpu_idle * 100:.3f} % of a core (ratio {cpu_idle / 0.05:.3f} vs the 5 % budget)")


if __name__ == "__main__":
    main()
