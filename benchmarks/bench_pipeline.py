"""Pipeline throughput (16x8 at 1 kHz, offline) and per-block latency (1 ms blocks).

    python -m benchmarks.bench_pipeline  (or python -m benchmarks.run pipeline)

Goal (issue 4): offline at least 200x real time on one core. The baseline is
one np.sum pass over the same int16 counts, timed side by side; the ratio says
how many such passes the whole pipeline costs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SECONDS = 30
OFFLINE_BLOCK = 1000
LATENCY_SECONDS = 10


def synthetic_counts(seconds: float):
    """A grasp with 10 Hz vibration over a soft background and a stiff inclusion, 2 counts noise."""
    from feedback.calibration import load_calibration
    from feedback.conditioning import HighPass
    from feedback.device_config import load_device_config

    dev = load_device_config()
    curve = load_calibration()
    n = int(seconds * dev.sample_rate_hz)
    t = np.arange(n) / dev.sample_rate_hz
    modulus = np.full((dev.rows, dev.cols), 20.0)
    modulus[5:9, 3:6] = 200.0
    ratio = curve.force_ratio(modulus)
    total = (0.2 * np.clip(t / 0.3, 0, 1) + 0.05 * np.sin(2 * np.pi * 10 * t))[:, None, None]
    forces = np.stack([ratio * total, np.broadcast_to(total, (n, *ratio.shape))], -1)
    hp = HighPass(dev.tau_s, dev.sample_rate_hz, forces.shape[1:])(forces)
    sens = np.stack([dev.rigid_mv_per_n, dev.total_mv_per_n], -1) * 1e-3
    counts = hp * sens / np.asarray(dev.info.volts_per_count)
    counts += np.random.default_rng(0).normal(0, 2.0, counts.shape)
    return dev, curve, np.clip(np.round(counts), -32768, 32767).astype(np.int16)


def main() -> None:
    from devices.types import FrameBlock
    from feedback.pipeline import Pipeline

    dev, curve, counts = synthetic_counts(SECONDS)
    n = counts.shape[0]
    t_us = (np.arange(n) * 1000).astype(np.uint64)
    block = FrameBlock(dev.info, counts, np.arange(n, dtype=np.uint32), t_us, t_us * 1e-6)
    pipe = Pipeline(dev, curve)

    def offline():
        pipe.reset()
        for a in range(0, n, OFFLINE_BLOCK):
            pipe.process(block.slice(a, a + OFFLINE_BLOCK))

    def baseline():
        np.sum(counts)

    offline()  # warm up
    best_pipe, best_sum, best_cpu = np.inf, np.inf, np.inf
    for _ in range(5):  # interleaved, best of five each (the machine is shared)
        s, c = time.perf_counter(), time.process_time()
        offline()
        best_pipe = min(best_pipe, time.perf_counter() - s)
        best_cpu = min(best_cpu, time.process_time() - c)
        s = time.perf_counter()
        baseline()
        best_sum = min(best_sum, time.perf_counter() - s)
    print(f"pipeline offline 16x8 @ 1 kHz, {OFFLINE_BLOCK}-frame blocks: "
          f"{SECONDS / best_pipe:.0f} x real time ({best_pipe / SECONDS * 1e3:.2f} ms per s of data; "
          f"CPU time {SECONDS / best_cpu:.0f} x real time) "
          f"(ratio {best_pipe / best_sum:.2f} vs baseline np.sum over the same counts, "
          f"{best_sum * 1e3:.3f} ms)")

    m = int(LATENCY_SECONDS * dev.sample_rate_hz)
    pipe.reset()
    lat = np.empty(m)
    hop = np.zeros(m, dtype=bool)
    blocks = [block.slice(i, i + 1) for i in range(m)]
    for i, b in enumerate(blocks):
        s = time.perf_counter()
        out = pipe.process(b)
        lat[i] = time.perf_counter() - s
        hop[i] = bool(out)
    base = np.empty(m)
    for i, b in enumerate(blocks):
        s = time.perf_counter()
        np.sum(b.counts)
        base[i] = time.perf_counter() - s
    p50, p99 = np.percentile(lat, [50, 99]) * 1e6
    b50 = np.percentile(base, 50) * 1e6
    h50, h99 = np.percentile(lat[hop], [50, 99]) * 1e6
    print(f"pipeline latency, 1 ms blocks: p50 {p50:.0f} us, p99 {p99:.0f} us "
          f"(ratio {p50 / b50:.2f} vs baseline np.sum of one frame, p50 {b50:.1f} us)")
    print(f"pipeline latency, 1 ms blocks that complete a hop: p50 {h50:.0f} us, p99 {h99:.0f} us")
    print(f"pipeline 1 ms blocks overall: {LATENCY_SECONDS / lat.sum():.0f} x real time")


if __name__ == "__main__":
    main()
