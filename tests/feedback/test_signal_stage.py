"""The signal stage's arithmetic against plain references (issue 14: it was made faster, not different).

Hops are summed a few at a time (``force_window._CHUNK_VALUES``), running sums
are taken row by row (``adaptive_window.cumsum_rows``): the maps must be the
same, bit for bit, whatever the chunk and however the stream is cut.
"""

from __future__ import annotations

import numpy as np
import pytest

from feedback import force_window
from feedback.adaptive_window import cumsum_rows
from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.device_config import load_device_config
from feedback.pipeline import Pipeline
from tests.feedback.synth import as_block, film_counts, vibration_force_n
from tests.feedback.test_pipeline import _fields, moduli_map

DEV = load_device_config()
CURVE = load_calibration()
CLASSES = load_classes()
RATE = DEV.sample_rate_hz


def _counts(n=4000, seed=3):
    total = vibration_force_n(n, RATE, 0.2, 0.05)
    total[2500:] = np.linspace(total[2500], 0.0, 200).tolist() + [0.0] * (n - 2700)
    counts = film_counts(DEV, CURVE.force_ratio(moduli_map()), total, noise_counts=2.0, seed=seed,
                         offset_counts=12.0).copy()
    counts[1200:1260, 2, 2, 1] = 32767  # saturated
    counts[1900:1903, 5, 1, 0] = -32768
    return counts


def _maps(block_or_counts, cuts):
    p = Pipeline(DEV, CURVE, CLASSES)
    return [m for a, b in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(block_or_counts[a:b]
            if isinstance(block_or_counts, np.ndarray) else block_or_counts.slice(a, b))]


def _assert_identical(maps, ref):
    assert len(maps) == len(ref) > 0
    for x, y in zip(maps, ref, strict=True):
        for u, v in zip(_fields(x), _fields(y), strict=True):
            np.testing.assert_array_equal(u, v)
        assert np.array_equal(x.flag, y.flag) and np.array_equal(x.invalid, y.invalid)
        assert x.alerts == y.alerts and x.edges == y.edges and x.thickness == y.thickness


@pytest.mark.parametrize("chunk_values", [1, 3 * 25 * 2 * 128, 1 << 30])
def test_hops_summed_a_chunk_at_a_time_give_the_maps_of_the_whole_block(monkeypatch, chunk_values):
    counts = _counts()
    n = len(counts)
    ref = _maps(as_block(DEV, counts), [0, n])
    assert any((m.flag == 0).any() for m in ref) and any(m.invalid.any() for m in ref)
    monkeypatch.setattr(force_window, "_CHUNK_VALUES", chunk_values)
    rng = np.random.default_rng(chunk_values % 1000)
    cuts = sorted({0, n, *rng.integers(1, n, 60).tolist()})
    _assert_identical(_maps(as_block(DEV, counts), cuts), ref)


def test_float_counts_with_missing_samples_cut_at_random_sizes():
    counts = _counts().astype(np.float64)
    counts[700:705, 4, 1, 0] = np.nan
    counts[3000, :, 3, 1] = np.nan
    n = len(counts)
    ref = _maps(counts, [0, n])
    rng = np.random.default_rng(8)
    cuts = sorted({0, n, *rng.integers(1, n, 90).tolist()})
    assert any(m.invalid[4, 1] for m in ref)
    _assert_identical(_maps(counts, cuts), ref)


def test_running_sums_row_by_row_are_numpys_cumsum():
    rng = np.random.default_rng(0)
    for shape in [(1, 3), (7, 5, 4), (40, 7, 300)]:
        a = rng.integers(-1000, 1000, shape).astype(float)
        np.testing.assert_array_equal(cumsum_rows(a), np.cumsum(a, axis=0))
        start = rng.integers(-1000, 1000, shape[1:]).astype(float)
        np.testing.assert_array_equal(cumsum_rows(a, start=start), start + np.cumsum(a, axis=0))
        y = rng.normal(size=shape)  # floats: the same additions in the same order
        np.testing.assert_array_equal(cumsum_rows(y), np.cumsum(y, axis=0))
    assert cumsum_rows(np.zeros((0, 4))).shape == (0, 4)


@pytest.mark.parametrize("taxels_at_a_time", [1, 37])
def test_windows_taken_a_few_taxels_at_a_time_restart_as_all_at_once(monkeypatch, taxels_at_a_time):
    from feedback import adaptive_window
    from tests.feedback.test_adaptive_window import _step_counts

    counts = _step_counts(n=4500)
    # a step where a third of the jaw moves to stiffer tissue: windows restart on some taxels only
    counts[3000:, :5] = _step_counts(e_after=20.0, n=4500)[3000:, :5]
    n = len(counts)
    ref_p = Pipeline(DEV, CURVE, CLASSES)
    ref = ref_p.process(as_block(DEV, counts))
    assert 0 < ref_p._window._windows.restarts
    monkeypatch.setattr(adaptive_window, "_TAXELS_AT_A_TIME", taxels_at_a_time)
    p = Pipeline(DEV, CURVE, CLASSES)
    b = as_block(DEV, counts)
    cuts = sorted({0, n, *np.random.default_rng(taxels_at_a_time).integers(1, n, 40).tolist()})
    maps = [m for a, c in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(b.slice(a, c))]
    assert p._window._windows.restarts == ref_p._window._windows.restarts
    _assert_identical(maps, ref)


def test_the_change_test_with_fewer_passes_decides_as_the_plain_one():
    from feedback.adaptive_window import _changed, _changed_fast

    rng = np.random.default_rng(2)

    def window_sums(hops, shape):
        n = np.full(shape, hops * 25.0)
        n[rng.random(shape) < 0.05] = rng.integers(0, 3)  # too few samples for a slope
        x = rng.normal(0, 50, (hops * 25, *shape)).round()
        y = (rng.uniform(0.1, 0.9, shape) * x + rng.normal(0, 5, x.shape)).round()
        x[:, rng.random(shape) < 0.05] = 3.0  # no dynamic signal: sxx == 0
        return np.stack([n, x.sum(0), y.sum(0), (x * x).sum(0), (x * y).sum(0), (y * y).sum(0), np.zeros(shape)])

    shape = (6, 300)
    for z, rel in ((5.0, 0.3), (0.5, 0.0), (0.0, 0.0)):
        recent, older = window_sums(4, shape), window_sums(16, shape)
        min_signal = rng.uniform(0, 400, shape[1:])
        want, _ = _changed(recent, older, z, rel, min_signal)
        got = _changed_fast(recent.copy(), older.copy(), z, rel, min_signal)
        assert want.any() and not want.all()
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.int16, np.float64])
@pytest.mark.parametrize("with_first", [False, True])
def test_hops_without_an_invalid_sample_sum_as_the_masked_path(monkeypatch, dtype, with_first):
    # the all-valid path (the device's layout, no mask) against the masked one given an all-true
    # mask: every hop sum, the held counts and the jaw's weighted counts (a swapped film, an
    # off-by-one weight, a wrong last frame would show here)
    monkeypatch.setattr(force_window, "_CHUNK_VALUES", 3 * 25 * 2 * 128)
    counts = _counts()[:1000].reshape(1000, -1, 2).astype(dtype)
    counts[:, :, 0] += np.arange(counts.shape[1], dtype=dtype)  # the films and taxels told apart
    fw = force_window.ForceWindow(DEV, Pipeline(DEV, CURVE).settings)
    hop = fw.hop_frames
    first = counts[:hop] if with_first else None
    rest = counts[hop:] if with_first else counts
    k = len(counts) // hop
    fast = fw._sum_hops(first, rest, k, None)
    fast_last = fw._last_held.copy()
    masked = fw._sum_hops(first, rest, k, np.ones(counts.shape[:2], dtype=bool))
    for u, v in zip(fast, masked, strict=True):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_array_equal(fast_last, fw._last_held)
    np.testing.assert_array_equal(fast[1][-1], counts[-1].T)  # held counts of the last frame: (2, taxels)
