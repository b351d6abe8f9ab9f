"""The compiled region alerts' arithmetic (feedback/alerts/region_core.py) against the numpy statement it replaced.

Streams of stiff and soft patches that come, grow, split and go, with missing
readings, out-of-range ones and ties, fed in random cuts from one hop to eighty
(the state, the last hop's marks, carried from cut to cut as the alerts carry
it), at several face shapes: the background bit for bit, the marks and the
regions equal. Deliberately wrong statements (4-neighbour regions, the
hysteresis left out, the median of every reading as the surround) are shown to
disagree on the same streams, so the comparison can fail.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from feedback.alerts import region_core
from feedback.alerts.stiff_spot import spot_marks
from tests.feedback import alert_regions_reference as reference


def _stream(rng, k: int, rows: int, cols: int):
    """(value, lower, usable) of k hops: a soft background, stiff patches drifting over it, gaps and ties."""
    base = rng.lognormal(np.log(20.0), 0.15, (k, rows, cols))
    value = base.copy()
    t = np.arange(k)
    for _ in range(3):
        r0, c0 = rng.uniform(0, rows), rng.uniform(0, cols)
        vr, vc = rng.normal(0, 0.05, 2)
        radius = rng.uniform(0.6, 2.5)
        contrast = rng.uniform(1.3, 4.0)
        on = (t % int(rng.integers(20, 90))) < rng.integers(10, 60)  # comes and goes
        rr, cc = np.mgrid[0:rows, 0:cols]
        d = np.hypot(rr[None] - (r0 + vr * t)[:, None, None], cc[None] - (c0 + vc * t)[:, None, None])
        value = np.where((d < radius) & on[:, None, None], value * contrast, value)
    value[rng.random(value.shape) < 0.02] = 20.0  # ties
    value[rng.random(value.shape) < 0.01] = 400.0  # out of range high (at the curve's ceiling)
    lower = value * rng.uniform(0.55, 1.0, value.shape)
    usable = rng.random(value.shape) < rng.uniform(0.6, 1.0)
    usable &= ~(rng.random((k, 1, 1)) < 0.05)  # now and then a hop with no reading at all
    value = np.where(usable, value, np.nan)
    lower = np.where(usable, lower, np.nan)
    return value, lower, usable


def _cuts(rng, k: int) -> list[int]:
    cuts = [0]
    while cuts[-1] < k:
        cuts.append(min(k, cuts[-1] + int(rng.choice([1, 1, 2, 3, int(rng.integers(1, 81))]))))
    return cuts


def _run(fn, arrays, cuts, rows, cols, *settings):
    """``fn`` over the cuts, the last hop's marks carried; its outputs concatenated over the hops."""
    prev = np.zeros((rows, cols), dtype=bool)
    parts = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        out = fn(*(x[a:b] for x in arrays), prev, *settings)
        prev = out[1][-1] if fn in (spot_marks, reference.stiff_spot_hops) else out[0][-1]
        parts.append(out)
    return [np.concatenate([p[j] for p in parts]) for j in range(len(parts[0]))]


SHAPES = [(16, 8), (64, 64), (5, 7), (3, 3), (2, 2), (1, 8)]


@pytest.mark.parametrize("shape", SHAPES)
def test_stiff_spot_core_equals_the_numpy_statement_in_random_cuts(shape):
    rows, cols = shape
    rng = np.random.default_rng(rows * 100 + cols)
    k = 300 if rows * cols < 1000 else 80
    spotted = 0
    for trial in range(4):
        arrays = _stream(rng, k, rows, cols)
        settings = (2.0, 1.6, 4, int(rng.integers(1, 5))) if trial else (1.5, 1.2, 1, 2)
        want = reference.stiff_spot_hops(*arrays, np.zeros(shape, dtype=bool), *settings)
        for cuts in (_cuts(rng, k), [0, k], list(range(k + 1))):
            got = _run(spot_marks, arrays, cuts, rows, cols, *settings)
            np.testing.assert_array_equal(got[0], want[0])  # background, bit for bit (NaN where none)
            for g, w in zip(got[1:], want[1:], strict=True):
                np.testing.assert_array_equal(g, w)
        spotted += int(want[3].sum())
    if rows * cols >= 16:
        assert 0 < spotted < 4 * k  # the streams have hops with spots and hops without


def _lump_stream(rng, k, rows, cols):
    value, lower, usable = _stream(rng, k, rows, cols)
    excess = np.log(np.where(usable, value / 20.0, np.nan)) + rng.normal(0, 0.02, value.shape)
    se = rng.uniform(0.03, 0.12, value.shape)
    se[rng.random(se.shape) < 0.01] = np.nan
    return excess, se


@pytest.mark.parametrize("shape", SHAPES)
def test_lump_core_equals_the_numpy_statement_in_random_cuts(shape):
    rows, cols = shape
    rng = np.random.default_rng(rows * 7 + cols)
    k = 300 if rows * cols < 1000 else 80
    found = 0
    for _ in range(4):
        arrays = _lump_stream(rng, k, rows, cols)
        settings = (5.0, 3.0, int(rng.integers(1, 4)))
        want = reference.lump_hops(*arrays, np.zeros(shape, dtype=bool), *settings)
        for cuts in (_cuts(rng, k), [0, k], list(range(k + 1))):
            got = _run(region_core.lump_hops, arrays, cuts, rows, cols, *settings)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
        found += int(want[1].sum())
    if rows >= 3 and cols >= 3:
        assert 0 < found < 4 * k


def _four_neighbour_spots(value, lower, usable, prev, *settings):
    background, marked, _, _ = reference.stiff_spot_hops(value, lower, usable, prev, *settings)
    labels, _ = ndimage.label(marked, structure=ndimage.generate_binary_structure(3, 1) & reference._IN_PLANE)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    spots = sizes[labels] >= settings[-1]
    return background, marked, spots, spots.any(axis=(1, 2))


def _no_hysteresis(value, lower, usable, prev, *settings):
    return reference.stiff_spot_hops(value, lower, usable, np.zeros_like(prev), *settings)  # per cut of one hop


def _whole_median(value, lower, usable, prev, contrast_on, contrast_off, min_surround, min_taxels):
    """The surround as every usable reading's median (the candidates not left out)."""
    background = reference._quantile_where(value, usable, 0.5)
    enough = (usable.reshape(len(value), -1).sum(axis=1) >= min_surround) & (background > 0)
    with np.errstate(invalid="ignore"):
        on = usable & (lower >= contrast_on * background[:, None, None]) & enough[:, None, None]
        keep = usable & (value >= contrast_off * background[:, None, None]) & enough[:, None, None]
    marked = reference._hysteresis(on, keep, prev)
    labels, _ = ndimage.label(marked, structure=reference._IN_PLANE)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    spots = sizes[labels] >= min_taxels
    return background, marked, spots, spots.any(axis=(1, 2))


@pytest.mark.parametrize("wrong", [_four_neighbour_spots, _no_hysteresis, _whole_median])
def test_a_wrong_statement_disagrees_on_these_streams(wrong):
    rows, cols = 16, 8
    rng = np.random.default_rng(5)
    arrays = _stream(rng, 300, rows, cols)
    settings = (2.0, 1.6, 4, 3)
    cuts = list(range(301))
    got = _run(spot_marks, arrays, cuts, rows, cols, *settings)
    bad = _run(wrong, arrays, cuts, rows, cols, *settings)
    assert any(not np.array_equal(g, b, equal_nan=True) for g, b in zip(got, bad, strict=True))


def test_a_hop_labelled_alone_has_the_regions_of_the_block_in_the_same_order():
    """The stiff spot describes a hop by labelling it alone; the block's labelling it replaced numbered the
    same regions in the same (row) order, so the largest region, ties to the first, is the same one."""
    rng = np.random.default_rng(11)
    eight = np.ones((3, 3), dtype=bool)
    for _ in range(3000):
        k, rows, cols = (int(v) for v in (rng.integers(1, 5), rng.integers(1, 17), rng.integers(1, 9)))
        marked = rng.random((k, rows, cols)) < rng.random()
        block, _ = ndimage.label(marked, structure=reference._IN_PLANE)
        for i in range(k):
            alone, n = ndimage.label(marked[i], structure=eight)
            present = np.unique(block[i][marked[i]])
            np.testing.assert_array_equal(block[i], np.where(marked[i], np.r_[0, present][alone], 0))
            assert len(present) == n
