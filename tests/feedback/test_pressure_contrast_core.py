"""The compiled pressure contrast (feedback/pressure_contrast_core.py) against the numpy statement it replaced
(tests/feedback/pressure_contrast_reference.py), on streams fed in random cuts, and deliberately broken
statements shown to disagree."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from feedback.calibration import load_calibration
from feedback.pressure_contrast import (
    ContrastReference,
    pressure_contrast,
    stiff_surface,
    surface_baseline_kpa,
)
from tests.feedback.pressure_contrast_reference import (
    reference_contrast,
    reference_fit,
    reference_stiff_surface,
    reference_surface_baseline_kpa,
)

HOPS = 240
# relative: the sums run in another order than BLAS's and LAPACK's, a few ulp apart, which a hop's fit
# carries through as its normal matrix's condition number allows: well conditioned (nearly every hop) to
# 1e-14..1e-11; where a column is nearly held by the ridge alone (a small face fitting almost as many
# parameters as it has taxels left, a tissue edge along the rim) condition numbers of 3e9 to 1.5e10 were
# measured, and those hops agree to ~cond x 1e-16, up to 5e-6
AGREE = 1e-9  # 90 % of the hops (every hop on faces of 128 taxels and more, on these streams)
# every hop: on the 77-sheet pattern one degenerate hop of the random stream (a scatter of 40 % in
# log) gives a contrast of 5.5e-300 on both sides, 2.0e-5 apart relative (3e-8 in its logarithm);
# the deliberately broken statements below disagree by 0.05 and more
ILL_CONDITIONED_AGREE = 1e-4


def stream(rows: int, cols: int, seed: int):
    """HOPS hops of a grasp that moves: the contact grows, shrinks, leaves a notch and a free edge, or covers
    the face; a lump that wanders and a stiff surface patch; 1 % noise; some taxels unread or stiffer than
    measurable; the thickness measured on most hops."""
    rng = np.random.default_rng(seed)
    i, j = np.indices((rows, cols))
    along, across = (i - (rows - 1) / 2) / max(rows / 2, 1), (j - (cols - 1) / 2) / max(cols / 2, 1)
    rim = np.exp(0.3 * np.exp(-np.minimum(i, rows - 1 - i)) + 0.2 * np.exp(-np.minimum(j, cols - 1 - j)))
    force = np.empty((HOPS, rows, cols))
    contact = np.empty((HOPS, rows, cols), bool)
    modulus = np.full((HOPS, rows, cols), 20.0)
    for h in range(HOPS):
        level = 0.05 * (1 + 0.5 * np.sin(h / 9))
        centre = (rows * (0.3 + 0.4 * np.sin(h / 23) ** 2), cols * (0.5 + 0.3 * np.cos(h / 17)))
        lump = 1 + 0.6 * np.exp(-((i - centre[0]) ** 2 + (j - centre[1]) ** 2) / 4)
        tilt = np.exp(0.2 * np.sin(h / 31) * along + 0.1 * across)
        force[h] = level * rim * lump * tilt * (1 + 0.01 * rng.standard_normal((rows, cols)))
        kind = (h // 12) % 5
        c = np.ones((rows, cols), bool)
        if kind == 1:  # the tissue ends inside the jaw
            c &= i < rows * (0.5 + 0.4 * np.sin(h / 5) ** 2)
        elif kind == 2:  # a notch
            c &= ~((np.abs(i - rows / 2) < rows / 5) & (j < cols / 3))
        elif kind == 3:  # a few taxels out at random, and one hop nearly off the tissue
            c &= rng.random((rows, cols)) > (0.95 if h % 12 == 0 else 0.1)
        contact[h] = c
        modulus[h][(np.abs(i - centre[0]) < 2) & (np.abs(j - centre[1]) < 2)] = 60.0  # a stiff surface patch
    modulus[rng.random(modulus.shape) < 0.05] = np.nan
    modulus[rng.random(modulus.shape) < 0.01] = np.inf
    force[rng.random(force.shape) < 0.005] = np.nan
    thickness = np.where(rng.random(HOPS) < 0.8, 6.0 + np.sin(np.arange(HOPS) / 13), np.nan)
    noise = 1e-4 * (1 + rng.random((rows, cols)))
    return force, contact, noise, modulus, thickness


def run_in_cuts(reference, data, seed, stage=pressure_contrast):
    """The stream fed to ``stage`` in random cuts of 1 to 100 hops, the results joined."""
    force, contact, noise, modulus, thickness = data
    rng = np.random.default_rng(seed)
    out, a = [], 0
    while a < HOPS:
        b = min(HOPS, a + int(rng.integers(1, 101)))
        out.append(stage(reference, force[a:b], contact[a:b], noise, modulus[a:b], thickness[a:b]))
        a = b
    return tuple(np.concatenate([getattr(p, k) for p in out]) for k in ("contrast", "contrast_se", "scale"))


def per_hop_relative(got, want) -> np.ndarray:
    """Each hop's largest relative difference of two results where the reference has a number; they must
    agree on which have none."""
    worst = np.zeros(len(got[-1]))
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(np.isnan(g), np.isnan(w))
        ok = np.isfinite(w)
        # relative to the reference's value; where that is exactly 0 (a taxel in contact carrying
        # no force has a contrast of 0), the difference itself
        d = np.where(ok, np.abs(g - w) / np.where(ok & (w != 0), np.abs(w), 1.0), 0.0)
        worst = np.maximum(worst, d.reshape(len(worst), -1).max(axis=1))
    return worst


def assert_agree(got, want):
    d = per_hop_relative(got, want)
    assert np.quantile(d, 0.9) < AGREE and d.max() < ILL_CONDITIONED_AGREE, (np.quantile(d, 0.9), d.max())


def worst_relative(got, want) -> float:
    return float(per_hop_relative(got, want).max())


@functools.cache
def shipped_pattern():
    return load_calibration().contrast_pattern


def reference_of(rows, cols, patterned):
    return ContrastReference(rows, cols, shipped_pattern()) if patterned else ContrastReference(rows, cols)


CASES = [(16, 8, True, 1), (16, 8, False, 2), (64, 64, False, 3), (12, 12, False, 5), (5, 7, False, 4),
         (8, 4, False, 6)]


@pytest.mark.parametrize("rows, cols, patterned, seed", CASES)
def test_the_compiled_fit_is_the_numpy_statement_in_any_cut(rows, cols, patterned, seed):
    if patterned and shipped_pattern() is None:
        pytest.skip("the shipped calibration has no uniform pattern")
    data = stream(rows, cols, seed)
    reference = reference_of(rows, cols, patterned)
    got = run_in_cuts(reference, data, seed)
    want = run_in_cuts(reference, data, seed + 100, reference_contrast)
    assert np.isfinite(got[0]).mean() > 0.5  # most hops have a reference: the fit ran
    assert_agree(got, want)
    # each hop is fitted on its own: another cut gives the same numbers bit for bit
    again = run_in_cuts(reference, data, seed + 200)
    for g, a in zip(got, again, strict=True):
        assert np.array_equal(g, a, equal_nan=True)


def test_the_stream_takes_the_pattern_and_the_fitted_rim():
    """The patterned case runs both of the reference's designs (the hops the pattern describes, the others)."""
    if shipped_pattern() is None:
        pytest.skip("the shipped calibration has no uniform pattern")
    force, contact, noise, modulus, thickness = stream(16, 8, 1)
    used = []

    def spy(reference, x, y, inside):
        used.append(reference.pattern is not None)
        return reference_fit(reference, x, y, inside)

    reference_contrast(reference_of(16, 8, True), force, contact, noise, modulus, thickness, fit=spy)
    assert True in used and False in used


def test_without_the_modulus_or_the_thickness():
    """No stiff surface left out without the ratio's reading, no pattern without the thickness."""
    force, contact, noise, modulus, thickness = stream(16, 8, 9)
    for patterned in (False, True):
        reference = reference_of(16, 8, patterned)
        for args in [(), (modulus,), (None, thickness)]:
            got = pressure_contrast(reference, force, contact, 1e-4, *args)
            want = reference_contrast(reference, force, contact, 1e-4, *args)
            assert_agree((got.contrast, got.contrast_se, got.scale), (want.contrast, want.contrast_se, want.scale))


def test_the_stiff_surface_is_the_numpy_statement_bit_for_bit():
    rng = np.random.default_rng(12)
    modulus = np.exp(rng.normal(3, 1, (400, 9, 5)))
    modulus[rng.random(modulus.shape) < 0.2] = np.nan
    modulus[rng.random(modulus.shape) < 0.05] = np.inf
    modulus[rng.random(modulus.shape) < 0.02] = -np.inf
    modulus[:20] = np.nan  # nothing read
    modulus[20:40] = np.round(modulus[20:40])  # ties
    usable = rng.random(modulus.shape) < 0.8
    usable[40:50] = False
    np.testing.assert_array_equal(surface_baseline_kpa(modulus, usable), reference_surface_baseline_kpa(modulus, usable))
    for contrast in (1.6, 2.0):
        np.testing.assert_array_equal(stiff_surface(modulus, usable, contrast),
                                      reference_stiff_surface(modulus, usable, contrast))
    assert stiff_surface(modulus, usable).any()


BROKEN = {
    "one reweighting fewer": functools.partial(reference_fit, iterations=7),
    "a biweight 10 % wider": functools.partial(reference_fit, biweight_c=1.1 * 4.685),
    "no reweighting at all": functools.partial(reference_fit, iterations=1),
    "the scale never capped": functools.partial(reference_fit, capped=False),
}


@pytest.mark.parametrize("name, patterned", [(name, True) for name in sorted(BROKEN)]
                         + [(name, False) for name in sorted(BROKEN) if "capped" not in name])
def test_a_broken_statement_disagrees(name, patterned):
    """What would catch a wrong core: each of these statements differs from it far beyond AGREE (on the
    fitted rim the scale stays under its cap on this stream, so the cap shows on the pattern only)."""
    if patterned and shipped_pattern() is None:
        pytest.skip("the shipped calibration has no uniform pattern")
    data = stream(16, 8, 7)
    reference = reference_of(16, 8, patterned)
    got = run_in_cuts(reference, data, 7)
    want = run_in_cuts(reference, data, 8, functools.partial(reference_contrast, fit=BROKEN[name]))
    assert worst_relative(got, want) > 0.01  # 100x the worst agreement of the true statement


def test_the_normal_matrices_are_the_direct_ones_with_tissue_edges():
    rng = np.random.default_rng(11)
    for shape in [(16, 8), (64, 64), (3, 3)]:
        ref = ContrastReference(*shape)
        usable = rng.random(shape) > 0.3
        x = ref.design(usable)
        assert x[:, -2:].any()  # the tissue's edge is in the design
        w = rng.random((2, x.shape[0])) * usable.ravel()
        np.testing.assert_allclose(ref.normal(w, x), np.einsum("mt,tp,tq->mpq", w, x, x), rtol=1e-12, atol=1e-13)
