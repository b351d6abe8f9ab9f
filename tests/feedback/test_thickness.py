"""The thickness tracker: the jaw gap where the jaw touched the tissue, frame by frame."""

import math

import numpy as np
import pytest

import feedback.thickness as T
from feedback.thickness import GAP_SD_MM, Thickness, ThicknessTracker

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


# ---------------------------------------------------------------- the stretches taken at once

class _FrameByFrame:
    """The tracker as it was before stretches of hops were taken at once (each hop frame by frame):
    the reference the vectorised one must equal to the bit."""

    def __init__(self, nominal_mm, nominal_sd_mm):
        self.nominal = Thickness(float(nominal_mm), float(nominal_sd_mm), False)
        self._gap = math.nan
        self._touch_gap = math.nan
        self._squeeze_mm = math.nan
        self._run = 0
        self._rest_n = math.nan
        self._quiet = np.empty(0)
        self._peak_n = 0.0

    def update(self, jaw_force_n, gaps_mm):
        out = []
        for force, gap in zip(np.asarray(jaw_force_n, dtype=float), np.asarray(gaps_mm, dtype=float),
                              strict=True):
            self._frames(force, gap)
            out.append(self._now())
        return out

    def _frames(self, force, gap):
        known = np.isfinite(gap) & (gap > 0)
        if math.isnan(self._rest_n):
            self._rest_n = float(np.median(force))
        start = 0
        while start < force.size:
            f, g, ok = force[start:] - self._rest_n, gap[start:], known[start:]
            if math.isnan(self._squeeze_mm):
                quiet = f < T.TOUCH_N
                if quiet.any():
                    self._quiet = np.concatenate([self._quiet, force[start:][quiet]])[-T.REST_FRAMES:]
                    self._rest_n = float(self._quiet.mean())
                run = T._runs(f >= T.ONSET_N, self._run)
                hit = np.flatnonzero(run >= T.ONSET_FRAMES)
                stop = hit[0] + 1 if hit.size else f.size
                onset_at = stop - 1 - (T.ONSET_FRAMES - 1) if hit.size else stop
                before = np.flatnonzero((f[:max(onset_at, 0)] < T.TOUCH_N) & ok[:max(onset_at, 0)])
                if before.size:
                    self._touch_gap = float(g[before[-1]])
                if hit.size:
                    self._squeeze_mm = self._touch_gap
                    if math.isnan(self._squeeze_mm):
                        first = np.flatnonzero(ok[:stop])
                        self._squeeze_mm = float(g[first[0]]) if first.size else math.nan
                    self._run = 0
                    self._peak_n = 0.0
                else:
                    self._run = int(run[-1])
            else:
                self._peak_n = max(self._peak_n, float(f.max()))
                run = T._runs(f < max(T.RELEASE_N, T.RELEASE_FRACTION * self._peak_n), self._run)
                hit = np.flatnonzero(run >= T.RELEASE_FRAMES)
                stop = hit[0] + 1 if hit.size else f.size
                if hit.size:
                    self._squeeze_mm = math.nan
                    self._touch_gap = math.nan
                    self._run = 0
                else:
                    self._run = int(run[-1])
            seen = np.flatnonzero(ok[:stop])
            if seen.size:
                self._gap = float(g[seen[-1]])
            start += stop

    def _now(self):
        if math.isnan(self._gap):
            return self.nominal
        if math.isnan(self._squeeze_mm):
            return Thickness(self._gap, GAP_SD_MM, True, self._gap)
        return Thickness(self._squeeze_mm, GAP_SD_MM, True, self._gap)


_STATE = ("_gap", "_touch_gap", "_squeeze_mm", "_run", "_rest_n", "_peak_n")


def _random_stream(rng, hops_n, hop):
    """Jaw force and gap of random grasps, idle spells, drift, spikes, gaps that come and go."""
    n = hops_n * hop
    force = np.zeros(n)
    gap = np.full(n, np.nan)
    t = 0
    rest = rng.normal(0, 0.02)
    while t < n:
        what = rng.integers(0, 5)
        length = int(rng.integers(1, 400))
        seg = slice(t, min(n, t + length))
        m = seg.stop - seg.start
        noise = rng.choice([0.0, 0.001, 0.004, 0.01]) * rng.standard_normal(m)
        drift = np.linspace(0, rng.normal(0, 0.01), m)
        if what == 0:  # idle, jaw open
            force[seg] = rest + drift + noise
        elif what == 1:  # a grasp: rise, hold (vibrating or not), fall
            peak = rng.choice([0.01, 0.03, 0.5, 5.0, 30.0])
            shape = np.sin(np.linspace(0, np.pi, m)) ** rng.choice([0.5, 1.0, 4.0])
            wiggle = rng.choice([0.0, 0.2]) * np.sin(np.arange(m) * 2 * np.pi / 100)
            force[seg] = rest + peak * shape * (1 + wiggle) + noise
        elif what == 2:  # held high (a grasp under way when the stream began)
            force[seg] = rest + rng.choice([0.02, 1.0, 25.0]) * (1 + 0.2 * np.sin(np.arange(m) / 16)) + noise
        elif what == 3:  # spikes
            force[seg] = rest + noise
            force[seg][rng.random(m) < 0.05] += rng.choice([0.03, 1.0])
        else:  # exactly constant (ties with the thresholds' arithmetic)
            force[seg] = rest + rng.choice([0.0, 0.005, 0.02, 0.01])
        mode = rng.integers(0, 4)
        if mode == 1:  # a jaw encoder: gap shrinking with force
            gap[seg] = np.maximum(0.1, 4.0 - 0.05 * (force[seg] - rest))
        elif mode == 2:  # some gaps missing or zero
            g = np.maximum(0.1, 3.0 - 0.05 * force[seg])
            g[rng.random(m) < 0.3] = np.nan
            g[rng.random(m) < 0.05] = 0.0
            gap[seg] = g
        if rng.random() < 0.05:
            force[seg.start + int(rng.integers(0, m))] = np.nan
        rest += rng.normal(0, 0.005)
        t = seg.stop
    return force.reshape(hops_n, hop), gap.reshape(hops_n, hop)


@pytest.mark.parametrize("seed", range(60))
def test_taking_hops_at_once_equals_frame_by_frame(seed):
    rng = np.random.default_rng(seed)
    hop = int(rng.choice([1, 7, 25, 50]))
    force, gap = _random_stream(rng, int(rng.integers(20, 400)), hop)
    if seed % 4 == 0:
        gap[:] = np.nan  # a device without a jaw encoder
    ref = _FrameByFrame(3.0, 1.0)
    new = ThicknessTracker(3.0, 1.0)
    a = 0
    while a < force.shape[0]:
        b = a + int(rng.integers(0, 60))
        want, got = ref.update(force[a:b], gap[a:b]), new.update(force[a:b], gap[a:b])
        assert got == want, (a, b)
        for name in _STATE:
            assert np.array_equal(getattr(new, name), getattr(ref, name), equal_nan=True), (name, a, b)
        assert np.array_equal(new._quiet, ref._quiet), (a, b)
        a = b
