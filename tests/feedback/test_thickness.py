"""The thickness tracker: the jaw gap where the jaw touched the tissue, frame by frame."""

import numpy as np
import pytest

from feedback.thickness import GAP_SD_MM, ThicknessTracker

HOP = 25


def hops(x):
    x = np.asarray(x, dtype=float)
    return x[: x.size // HOP * HOP].reshape(-1, HOP)


def grasp(thickness=4.0, approach_mm_per_s=20.0, rest_n=0.0, noise_n=0.0, seed=0):
    """A jaw closing at constant speed from 6 mm above the tissue, touching at frame 300,
    then squeezing (force rising as the gap falls, 1 N per 0.1 mm), held, released."""
    rng = np.random.default_rng(seed)
    n = 2000
    f = np.arange(n)
    touch = 300
    gap = np.where(f < touch, thickness + (touch - f) * approach_mm_per_s / 1000.0, np.nan)
    squeeze = np.clip((f - touch) / 300.0, 0, 1) * 0.5  # mm, over 0.3 s
    squeeze = np.where(f > 1500, squeeze * np.clip(1 - (f - 1500) / 100.0, 0, 1), squeeze)
    gap = np.where(f >= touch, thickness - squeeze, gap)
    force = np.where(f >= touch, squeeze * 10.0, 0.0) + rest_n + noise_n * rng.standard_normal(n)
    return force, gap, touch


@pytest.mark.parametrize("rest_n,noise_n", [(0.0, 0.0), (-0.015, 0.002), (0.03, 0.002)])
def test_the_thickness_is_the_gap_at_the_touch_not_the_open_jaw(rest_n, noise_n):
    force, gap, touch = grasp(rest_n=rest_n, noise_n=noise_n)
    tracker = ThicknessTracker(3.0, 1.0)
    out = tracker.update(hops(force), hops(gap))
    held = out[touch // HOP + 4]
    assert held.measured and held.sd_mm == GAP_SD_MM
    assert held.mm == pytest.approx(4.0, abs=0.01)  # the approach went by at 20 um per frame
    assert out[1400 // HOP].mm == held.mm  # kept while squeezing
    assert out[2 // HOP].mm > 9.0  # before the grasp it follows the open jaw


def test_chopping_does_not_change_it_and_a_second_grasp_measures_again():
    force, gap, touch = grasp(noise_n=0.002, seed=3)
    force2, gap2, _ = grasp(thickness=2.5, noise_n=0.002, seed=4)
    f, g = np.concatenate([force, force2]), np.concatenate([gap, gap2])
    whole = ThicknessTracker(3.0, 1.0).update(hops(f), hops(g))
    tracker = ThicknessTracker(3.0, 1.0)
    parts = []
    hf, hg = hops(f), hops(g)
    for a in range(0, len(hf), 7):
        parts += tracker.update(hf[a:a + 7], hg[a:a + 7])
    assert parts == whole
    assert whole[(2000 + touch) // HOP + 4].mm == pytest.approx(2.5, abs=0.01)


def test_a_spike_is_not_a_grasp_and_no_gap_is_the_nominal_assumed():
    force, gap, _ = grasp()
    force[:300] = 0.0
    force[100:103] = 1.0  # three frames: noise, not a squeeze
    out = ThicknessTracker(3.0, 1.0).update(hops(force[:300]), hops(gap[:300]))
    assert all(t.mm > 4.0 for t in out)  # still following the open jaw: no squeeze began
    none = ThicknessTracker(3.0, 1.0).update(hops(force), hops(np.full(force.size, np.nan)))
    assert all(not t.measured and t.mm == 3.0 and t.sd_mm == 1.0 for t in none)
    assert none[-1].describe() == "thickness assumed 3.0 +- 1.0 mm"
