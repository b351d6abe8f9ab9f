"""Invert and classify 10^7 taxel ratios, against one np.clip pass over the same array.

    python -m benchmarks.bench_classify  (or python -m benchmarks.run classify)

Goal (issue 2): invert + classify within 10x of the np.clip pass. The baseline
allocates its result like invert and classify do; np.clip into a preallocated
array (no page faults on fresh memory) is printed too.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

N = 10_000_000
REPEATS = 5


def best_of(fn, repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    from feedback.calibration import load_calibration
    from feedback.classes import load_classes

    curve = load_calibration()
    classes = load_classes()
    rng = np.random.default_rng(0)
    r_lo, r_hi = curve.ratio_range
    # Mostly in range, some out of range on both sides, 1% no reading.
    ratio = rng.uniform(r_lo - 0.05, r_hi + 0.005, N)
    ratio[rng.random(N) < 0.01] = np.nan
    se = np.full(N, 0.01)
    previous = classes.classify(*_estimate(curve, ratio))
    clip_out = np.empty(N)

    def baseline():
        np.clip(ratio, r_lo, r_hi)  # allocates its result, as invert does

    def baseline_preallocated():
        np.clip(ratio, r_lo, r_hi, out=clip_out)

    def invert_classify():
        est = curve.invert(ratio)
        classes.classify(est.modulus_kpa, est.flag)

    def invert_se_classify_hysteresis():
        est = curve.invert(ratio, se)
        classes.classify(est.modulus_kpa, est.flag, previous)

    t_clip = best_of(baseline)
    rows = [("np.clip (baseline)", t_clip),
            ("np.clip into a preallocated array", best_of(baseline_preallocated)),
            ("invert + classify", best_of(invert_classify)),
            ("invert with ratio_se + classify with hysteresis", best_of(invert_se_classify_hysteresis))]
    for name, t in rows:
        print(f"{name}: {N / t / 1e6:.1f} Mtaxel/s, {t * 1e3:.1f} ms for 10^7 "
              f"(ratio {t / t_clip:.2f} vs baseline)")


def _estimate(curve, ratio):
    est = curve.invert(ratio)
    return est.modulus_kpa, est.flag


if __name__ == "__main__":
    main()
