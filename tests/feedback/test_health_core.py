"""The compiled health checks (feedback/health_core.py) against their numpy statement (health_reference.py).

The stream is synthetic and made to raise every fault: a dead film, a stuck one,
an intermittent one, a noisy one, a rigid film whose gain moved, a drifting
offset, with grasps coming and going (offsets are tracked while the jaw is
open), readings missing at random and NaN forces out of contact. The same hops
go through both in blocks of random sizes (one hop, as the live window feeds
them, up to a hundred): the fault codes and films must be equal, the offsets,
noise and gain departures equal to rounding (the reference's smoothing over
several hops at once is an unrolled product, the core's a step a hop).

What would have caught a wrong core: each deliberately broken reference below
(a smoothing constant 10 % off, the rim's correction of the gain check left out,
the offset's neighbourhood including the taxel itself, the dead and stuck levels
swapped) disagrees with the core on this stream, so this stream exercises what
each of them changes.
"""

import dataclasses

import numpy as np
import pytest

from feedback.health import HealthMonitor, HealthSettings, TaxelFault
from tests.feedback import health_reference
from tests.feedback.health_reference import ReferenceHealthMonitor

HOP_S = 0.025


def stream(rows, cols, films, hops, seed):
    """(d3_counts2, mean_counts (hops, 2, taxels), ratio, fresh, total force, contact (hops, rows, cols))."""
    rng = np.random.default_rng(seed)
    n = rows * cols
    sd = rng.uniform(0.8, 1.5, (2, n))  # each film's noise RMS, counts
    t = np.arange(hops) * HOP_S
    grasp = (t % 2.8) > 1.0  # open 1 s, closed 1.8 s
    d3 = rng.chisquare(22, (hops, 2, n)) * 20.0 * sd ** 2
    mean = rng.normal(0.0, 0.3, (hops, 2, n)) + 40.0 * grasp[:, None, None]
    ratio = np.full((hops, rows, cols), 0.3) * rng.uniform(0.99, 1.01, (hops, rows, cols))
    total = np.full((hops, rows, cols), 0.5) * rng.uniform(0.97, 1.03, (hops, rows, cols))
    contact = np.broadcast_to(grasp[:, None, None], (hops, rows, cols)).copy()
    contact &= rng.random(contact.shape) > 0.02
    fresh = contact & (rng.random(contact.shape) > 0.1)
    if n >= 6:
        d3[100:, 1, 0] = 0.0  # the first taxel's total film dead at 0 from hop 100
        mean[100:, 1, 0] = 0.0
        d3[200:, 0, 1], mean[200:, 0, 1] = 0.0, 1234.0  # stuck
        for start in range(150, hops, 80):  # intermittent: flat for 6 hops every 2 s
            d3[start:start + 6, 1, 2] = 0.0
        d3[300:, 0, 3] *= 40.0  # noisy
        mean[:, 0, 4] += 0.05 * np.arange(hops)  # drifting
    rim = np.zeros((rows, cols))
    rim[[0, -1], :] += 1
    rim[:, [0, -1]] += 1
    total *= 1.0 + 0.3 * rim  # the rim carries more load, a corner most
    if rows >= 3 and cols >= 3:  # a rigid film's gain moved, inside and on an edge: the ratio, not the total
        ratio[150:, rows // 2, cols // 2] *= 1.35
        ratio[150:, rows - 1, cols // 2] *= 1.35
    ratio[rng.random(ratio.shape) < 0.03] = np.nan
    total = np.where(contact, total, np.nan)
    if films == 1:
        d3[:, 0], mean[:, 0] = np.nan, np.nan  # the force-only channel the monitor does not read
    return d3, mean, ratio, fresh, total, contact


def run(monitor, data, cuts):
    """Each hop's HopHealth fields, fed in the blocks ``cuts`` makes, and the gain departures at the end."""
    d3, mean, ratio, fresh, total, contact = data
    out = {"fault": [], "films": [], "offset_counts": [], "noise_counts": []}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        h = monitor.update(d3[a:b], mean[a:b], 25, ratio[a:b], fresh[a:b], total[a:b], contact[a:b])
        for name in out:
            out[name].append(getattr(h, name))
    return {name: np.concatenate(v) for name, v in out.items()}, monitor.gain_departure()


def cuts_of(hops, seed):
    rng = np.random.default_rng(seed)
    sizes = rng.choice([1, 1, 1, 2, 3, 7, 40, 100], size=hops)
    return sorted({0, hops, *np.cumsum(sizes)[np.cumsum(sizes) < hops].tolist()})


def disagreement(got, want):
    """The first difference between two runs, or None: codes exactly, numbers to rounding."""
    (g, g_er), (w, w_er) = got, want
    for name in ("fault", "films"):
        if not np.array_equal(g[name], w[name]):
            return f"{name} differs at {np.argwhere(g[name] != w[name])[:3].tolist()}"
    for name in ("offset_counts", "noise_counts"):
        if not np.allclose(g[name], w[name], rtol=1e-9, atol=1e-9, equal_nan=True):
            return f"{name} differs"
    if not np.allclose(g_er, w_er, rtol=1e-9, atol=1e-12):
        return "gain departure differs"
    return None


CASES = [((16, 8), 2, True), ((16, 8), 2, False), ((16, 8), 1, True), ((5, 7), 2, True), ((64, 64), 2, True),
         ((2, 2), 2, True), ((1, 8), 2, True), ((3, 3), 2, True)]


@pytest.mark.parametrize("shape, films, gain_check", CASES)
def test_the_compiled_checks_are_the_numpy_checks(shape, films, gain_check):
    rows, cols = shape
    hops = 200 if rows * cols > 1000 else 700
    data = stream(rows, cols, films, hops, seed=rows * cols + films)
    settings = HealthSettings(gain_check=gain_check)
    want = run(ReferenceHealthMonitor(rows, cols, films, HOP_S, settings), data, [0, hops])
    for seed in range(2):
        got = run(HealthMonitor(rows, cols, films, HOP_S, settings), data, cuts_of(hops, seed))
        assert disagreement(got, want) is None, (shape, films, gain_check, seed)
    if (rows, cols) == (16, 8):  # the stream raises each fault it was made with
        raised = {TaxelFault(int(v)) for v in np.unique(want[0]["fault"])} - {TaxelFault.NONE}
        expected = {TaxelFault.DEAD, TaxelFault.INTERMITTENT}  # on the total film
        if films == 2:  # on the rigid film
            expected |= {TaxelFault.STUCK, TaxelFault.NOISY} | ({TaxelFault.GAIN} if gain_check else set())
        assert raised == expected


class _SlowNoise(ReferenceHealthMonitor):
    """Broken: the noise smoothed 10 % slower."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self._a_noise *= 0.9


class _NoRim(ReferenceHealthMonitor):
    """Broken: the gain check's total departure not taken relative to the same rim position."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self._rim = np.full(self.shape, 7, np.int8)


def _mean_with_self(a):
    """Broken: the neighbourhood's mean includes the taxel itself."""
    finite = np.isfinite(a)
    n = np.zeros(a.shape)
    total = np.zeros(a.shape)
    rows, cols = a.shape[1:]
    padded = np.zeros((a.shape[0], rows + 2, cols + 2))
    have = np.zeros_like(padded)
    padded[:, 1:-1, 1:-1], have[:, 1:-1, 1:-1] = np.where(finite, a, 0.0), finite
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            total += padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
            n += have[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / n, np.nan)


@pytest.mark.parametrize("broken", ["slow noise", "no rim", "neighbourhood with itself", "rail swapped"])
def test_a_broken_statement_disagrees_with_the_core(broken, monkeypatch):
    """Each change to the statement is seen: the comparison above would catch the same change in the core."""
    rows, cols, films = 16, 8, 2
    data = stream(rows, cols, films, 700, seed=rows * cols + films)
    cls = {"slow noise": _SlowNoise, "no rim": _NoRim}.get(broken, ReferenceHealthMonitor)
    if broken == "neighbourhood with itself":
        monkeypatch.setattr(health_reference, "_neighbour_mean", _mean_with_self)
    if broken == "rail swapped":  # a constant film read as dead at the rail and stuck at 0
        monkeypatch.setattr(health_reference, "RAIL_COUNT", 1)
    want = run(cls(rows, cols, films, HOP_S), data, [0, 700])
    got = run(HealthMonitor(rows, cols, films, HOP_S), data, cuts_of(700, 0))
    assert disagreement(got, want) is not None


def test_settings_given_as_integers_take_the_same_core():
    """Integer thresholds (a device file's ``noisy_ratio = 3``) reach the compiled core as numbers it takes."""
    settings = dataclasses.replace(HealthSettings(), noisy_ratio=3, intermittent_on=2, gain_floor=1)
    data = stream(16, 8, 2, 100, seed=1)
    got = run(HealthMonitor(16, 8, 2, HOP_S, settings), data, [0, 50, 100])
    want = run(ReferenceHealthMonitor(16, 8, 2, HOP_S, settings), data, [0, 100])
    assert disagreement(got, want) is None


def test_the_cores_plane_median_is_numpys_median():
    """The films' median noise, found by selection: np.median over the plane bit for bit, ties, NaN and inf."""
    from feedback.health_core import _plane_median

    rng = np.random.default_rng(5)
    for trial in range(3000):
        n = int(rng.integers(1, 300))
        a = rng.normal(size=(n, 1)) ** 2 * rng.choice([1e-3, 1.0, 1e6])
        if trial % 3 == 0:
            a = np.round(a, 1)  # ties
        if trial % 5 == 0:
            a[rng.random(a.shape) < 0.5] = 0.0
        if trial % 7 == 0:
            a[rng.random(a.shape) < 0.05] = np.inf
        if trial % 11 == 0:
            a[rng.random(a.shape) < 0.05] = np.nan
        assert np.array_equal(_plane_median(a, np.empty(n)), np.median(a), equal_nan=True), trial


def test_the_cores_neighbour_median_is_the_statements():
    """The gain check's median of 8 neighbours (a sorting network, NaN as +inf): the statement's NaN median
    bit for bit, with ties, NaN and both infinities among them."""
    from feedback.health_core import _neighbour_median
    from tests.feedback.health_reference import _nanmedian

    rng = np.random.default_rng(6)
    values = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.5, 0.5, 1.0], size=(4000, 8))
    values[:2000] = np.where(rng.random((2000, 8)) < 0.3, values[:2000], rng.normal(size=(2000, 8)))
    want = _nanmedian(values, axis=1)
    got = np.array([_neighbour_median(v, np.empty(8)) for v in values])
    assert np.array_equal(got, want, equal_nan=True)
