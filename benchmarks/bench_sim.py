"""Simulation speed for a 16 x 8 jaw at 1 kHz, as a multiple of real time, beside the pipeline's.

    python -m benchmarks.bench_sim  (or python -m benchmarks.run sim)

The simulator generates SECONDS of frames in 10 ms blocks (what SimulatedSource
asks for); the feedback pipeline then processes the same frames in the same
blocks, in the same process, as the baseline. Printed: each as a multiple of
real time, with the simulator's ratio to the pipeline. Best of REPEATS.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SECONDS = 10.0
BLOCK_FRAMES = 10  # 10 ms at 1 kHz
REPEATS = 3


def _phantom(name: str, **extra):
    """A shipped phantom, or one with extra keys (stiffening, prony) on top of it."""
    import dataclasses

    from sim.phantoms import load_phantom

    phantom = load_phantom(name)
    return dataclasses.replace(phantom, **extra) if extra else phantom


def _simulate(name: str, block_frames: int = BLOCK_FRAMES, phantom_keys: dict | None = None,
              **settings) -> tuple[float, np.ndarray, object]:
    from sim.forward import TissueSimulator
    from sim.grasp import GraspProfile

    best = float("inf")
    counts = None
    sim = None
    for _ in range(REPEATS):
        sim = TissueSimulator(_phantom(name, **(phantom_keys or {})), profile=GraspProfile(), seed=0, **settings)
        n = int(SECONDS * sim.info.sample_rate_hz)
        start = time.perf_counter()
        blocks = [sim.generate(block_frames) for _ in range(n // block_frames)]
        best = min(best, time.perf_counter() - start)
        counts = np.concatenate(blocks)
    return best, counts, sim.info


def _pipeline(info, counts: np.ndarray) -> float:
    from devices.types import FrameBlock
    from feedback.pipeline import Pipeline

    n = counts.shape[0]
    frames = np.arange(n)
    t_us = np.round(frames * 1e6 / info.sample_rate_hz).astype(np.uint64)
    blocks = [FrameBlock(info, counts[a:a + BLOCK_FRAMES], frames[a:a + BLOCK_FRAMES].astype(np.uint32),
                         t_us[a:a + BLOCK_FRAMES], t_us[a:a + BLOCK_FRAMES] * 1e-6)
              for a in range(0, n, BLOCK_FRAMES)]
    best = float("inf")
    for _ in range(REPEATS):
        pipeline = Pipeline()
        start = time.perf_counter()
        for block in blocks:
            pipeline.process(block)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    sim_s, counts, info = _simulate("liver-with-tumour")
    big_s, _, _ = _simulate("liver-with-tumour", block_frames=100)
    pulse_s, _, _ = _simulate("artery-under-fat")
    nonlin_s, _, _ = _simulate("liver-with-tumour", phantom_keys={"stiffening": "neo-hookean"})
    prony_s, _, _ = _simulate("liver-with-tumour", phantom_keys={"prony": ((0.5, 0.05),)})
    ideal_s, _, _ = _simulate("liver-with-tumour", film_mismatch=0.0, tau_mismatch=0.0)
    pipe_s = _pipeline(info, counts)
    pipe_x = SECONDS / pipe_s
    print(f"# {info.rows}x{info.cols} at {info.sample_rate_hz:g} Hz, {SECONDS:g} s of frames in "
          f"{BLOCK_FRAMES}-frame blocks, best of {REPEATS}; baseline: the feedback pipeline on the same frames")
    print(f"pipeline (baseline): {pipe_x:.1f} x real time")
    for label, seconds in (("simulator, static phantom (liver-with-tumour)", sim_s),
                           ("simulator, static phantom, 100-frame blocks", big_s),
                           ("simulator, pulsing vessel (artery-under-fat)", pulse_s),
                           ("simulator, strain stiffening (neo-Hookean)", nonlin_s),
                           ("simulator, viscoelastic (one Prony branch)", prony_s),
                           ("simulator, ideal films (one time constant)", ideal_s)):
        x = SECONDS / seconds
        print(f"{label}: {x:.1f} x real time (ratio {x / pipe_x:.2f} vs baseline)")


if __name__ == "__main__":
    main()
