"""Step response of the stiffness reading: how soon the map says that the tissue became stiffer.

    python -m benchmarks.run step   (or python -m benchmarks.bench_step)

Two steps, each through the shipped pipeline (adaptive window, docs/pipeline.md)
and, side by side in the same process as the baseline, the same pipeline with
a fixed 0.5 s window (``change_z=0``, the window of before):

- a simulated grasp (the tissue simulator holding liver-with-tumour with a 6 N
  squeeze vibrating at 10 Hz) moved at 3 s from parenchyma (6 kPa) onto the
  tumour (60 kPa); measured on the taxels whose true modulus rose at least
  twofold;
- a 20 -> 80 kPa step under every taxel of the 16 x 8 array (10 Hz vibration,
  2 counts of noise), frames synthesised forward through the films.

Both are fed in 25-frame blocks. For each taxel the step's 90 % point is the
first map (its device time, so what the estimator adds, not the renderer) from
which on the reading stays within 10 % of the step of its settled value (90 %
of the way from its settled reading before to its settled reading after, the
means over the last second before the step and over the last second of the run,
and no overshoot beyond 110 %); printed is the median over the taxels, with its
ratio to the window length. The noise of the settled reading is each taxel's standard
deviation over that last second relative to its mean, median over taxels.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BLOCK = 25
STEP_S = 3.0
END_S = 6.0


def _readings(counts_blocks, info, settings, jaw_gaps=None):
    """Map times (s) and modulus readings (k, rows, cols) of blocks through a pipeline with ``settings``."""
    from devices.types import FrameBlock
    from feedback.pipeline import Pipeline

    p = Pipeline(settings=settings) if info is None else Pipeline(settings=settings, device=info)
    times, moduli = [], []
    frame = 0
    for i, counts in enumerate(counts_blocks):
        n = counts.shape[0]
        seq = np.arange(frame, frame + n, dtype=np.uint32)
        t_us = (np.arange(frame, frame + n) * 1000).astype(np.uint64)
        gaps = None if jaw_gaps is None else jaw_gaps[i]
        block = FrameBlock(p.device.info, counts, seq, t_us, t_us * 1e-6, jaw_gap_mm=gaps) if gaps is not None \
            else FrameBlock(p.device.info, counts, seq, t_us, t_us * 1e-6)
        for m in p.process(block):
            times.append(m.t_s)
            moduli.append(np.asarray(m.modulus_kpa, float))
        frame += n
    return np.asarray(times), np.asarray(moduli)


def step_figures(times: np.ndarray, moduli: np.ndarray, taxels: np.ndarray) -> tuple[float, float]:
    """(median 90 % time after the step in ms, median relative noise of the settled reading in %).

    A taxel's 90 % time is its first map after the step from which on its
    reading stays within 10 % of the step of its settled value: 90 % of the way
    there, and no overshoot beyond 110 % (a reading that leaps past the truth
    and comes back later has not answered yet). No reading counts as not there.
    """
    moduli = moduli.reshape(len(times), -1)[:, taxels]
    lo = np.nanmean(moduli[(times >= STEP_S - 1.0) & (times < STEP_S)], axis=0)
    settled = moduli[times >= END_S - 1.0]
    hi = np.nanmean(settled, axis=0)
    post = times >= STEP_S
    inside = np.abs(moduli[post] - hi[None]) <= 0.1 * np.abs(hi - lo)[None]  # NaN: outside
    # from the last map outside the band on, it stays inside
    outside = ~inside
    last_out = np.where(outside.any(axis=0), outside.shape[0] - 1 - np.argmax(outside[::-1], axis=0), -1)
    first_in = last_out + 1
    t_post = times[post]
    t90 = np.where(first_in < t_post.size, t_post[np.minimum(first_in, t_post.size - 1)] - STEP_S, np.nan)
    noise = np.nanstd(settled, axis=0) / hi
    return float(np.nanmedian(t90) * 1e3), float(np.nanmedian(noise) * 100)


def simulated_move():
    """Blocks of a held, vibrating grasp on liver parenchyma moved onto its tumour at STEP_S; stepped taxels."""
    from sim.forward import TissueSimulator
    from sim.grasp import GraspProfile
    from sim.phantoms import load_phantom

    phantom = load_phantom("liver-with-tumour")
    tumour = phantom.inclusions[0].center_mm
    soft = (45.0, 15.0)
    sim = TissueSimulator(phantom, profile=GraspProfile.hold_and_vibrate(), position_mm=soft, seed=3)
    before = sim.taxel_modulus_kpa()
    blocks, gaps = [], []
    n_blocks = int(END_S * sim.info.sample_rate_hz) // BLOCK
    for i in range(n_blocks):
        if i == int(STEP_S * sim.info.sample_rate_hz) // BLOCK:
            sim.set_position(*tumour)
        blocks.append(sim.generate(BLOCK))
        gaps.append(sim.last_jaw_gaps_mm())
    after = sim.taxel_modulus_kpa()
    stepped = np.flatnonzero((after >= 2.0 * before).ravel())
    return blocks, gaps, stepped


def synthetic_step():
    """Blocks of a 20 -> 80 kPa step at STEP_S under every taxel: 10 Hz vibration, 2 counts of noise."""
    from feedback.calibration import load_calibration
    from feedback.conditioning import FilmForward
    from feedback.device_config import load_device_config

    dev = load_device_config()
    curve = load_calibration()
    rate = dev.sample_rate_hz
    t = np.arange(int(END_S * rate)) / rate
    total = 0.2 * np.clip(t / 0.3, 0, 1) + 0.05 * np.sin(2 * np.pi * 10 * t)
    ratio = np.where(t < STEP_S, float(curve.force_ratio(20.0)), float(curve.force_ratio(80.0)))
    forces = np.empty((t.size, dev.rows, dev.cols, 2))
    forces[..., 1] = total[:, None, None]
    forces[..., 0] = (ratio * total)[:, None, None]
    noise = np.random.default_rng(0).normal(0.0, 2.0, forces.shape)
    counts = FilmForward(dev).counts(forces, noise)
    return [counts[a:a + BLOCK] for a in range(0, len(counts), BLOCK)], np.arange(dev.rows * dev.cols)


def main(argv: list[str] | None = None) -> int:
    from feedback.pipeline import PipelineSettings

    shipped = PipelineSettings()
    fixed = PipelineSettings(change_z=0.0)
    window_ms = shipped.window_s * 1e3
    cases = (("simulated grasp moved from 6 kPa parenchyma onto a 60 kPa tumour", simulated_move),
             ("20 -> 80 kPa under every taxel, 10 Hz, 2 counts noise", synthetic_step))
    for label, make in cases:
        start = time.perf_counter()
        made = make()
        blocks, taxels = made[0], made[-1]
        gaps = made[1] if len(made) == 3 else None
        figures = {}
        for name, settings in (("adaptive", shipped), ("fixed", fixed)):
            times, moduli = _readings(blocks, None, settings, gaps)
            figures[name] = step_figures(times, moduli, taxels)
        (t_a, n_a), (t_f, n_f) = figures["adaptive"], figures["fixed"]
        print(f"-- {label} ({len(taxels)} taxels stepped; {time.perf_counter() - start:.1f} s)")
        print(f"step response 90%: {t_a:.0f} ms (ratio {t_a / window_ms:.2f} vs the window length "
              f"{window_ms:.0f} ms; fixed window {t_f:.0f} ms, ratio {t_a / t_f:.2f} to it)")
        print(f"settled reading noise: {n_a:.2f} % of the reading (fixed 0.5 s window {n_f:.2f} %, "
              f"ratio {n_a / n_f:.2f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
