"""Uniform tissue's pattern measured on sheets of known thickness and modulus, and the contrast on it.

Synthetic sheets: a face whose end rows and side columns carry more by amounts that grow with
the sheet's log thickness and fall with its log modulus (as the simulated jaw's do), a fixed
per-taxel gain residue, and each sheet's own level and plane. What would catch a wrong answer: a
pattern not looked up at the grasp's thickness and modulus (a sheet between the calibrated ones
would keep its rim), a misfit measured on the sheets it was made from (zero where a sheet left out
shows more), a reference whose free terms take a broad lump (its contrast would fall as on the rim
fitted each hop), a pattern applied to a face of another geometry or to a hop it does not describe.
"""

import dataclasses

import numpy as np
import pytest

from devices.errors import InvalidValueError
from feedback.pressure_contrast import ContrastReference, contrast_reference_for, pressure_contrast
from feedback.uniform_pattern import MISFIT_FLOOR, UniformPattern

ROWS, COLS = 16, 8
ROW, COL = np.indices((ROWS, COLS))
FROM_END, FROM_SIDE = np.minimum(ROW, ROWS - 1 - ROW), np.minimum(COL, COLS - 1 - COL)
END = np.exp(-FROM_END / 1.5)
SIDE = np.exp(-FROM_SIDE / 1.2)
GAIN = 1.0 + 0.01 * np.random.default_rng(4).standard_normal((ROWS, COLS))
GRID = [(t, e) for t in (1.5, 3.0, 6.0, 12.0) for e in (3.0, 30.0, 300.0)]


def rim(t_mm, e_kpa):
    """The end and side factors of a sheet: linear in log thickness and log modulus (interpolation exact)."""
    return 0.2 * np.log(t_mm) - 0.05 * np.log(e_kpa) + 0.3, 0.3 * np.log(t_mm) - 0.04 * np.log(e_kpa) + 0.3


def sheet(t_mm, e_kpa, level=0.05, tilt=(0.0, 0.0)):
    end, side = rim(t_mm, e_kpa)
    plane = tilt[0] * (ROW - 7.5) / 7.5 + tilt[1] * (COL - 3.5) / 3.5
    return level * GAIN * np.exp(end * END + side * SIDE + plane)


def pattern_of(grid=GRID, maps=None):
    maps = maps if maps is not None else [sheet(t, e, 0.04 + 0.01 * n) for n, (t, e) in enumerate(grid)]
    return UniformPattern.from_forces(maps, [t for t, _ in grid], [e for _, e in grid], 1.0)


def contrast(ref, force, t_mm, e_kpa, contact=None):
    contact = np.ones((ROWS, COLS), bool) if contact is None else contact
    return pressure_contrast(ref, force[None], contact[None], 0.0, np.where(contact, e_kpa, np.nan)[None],
                             np.array([t_mm]))


def test_a_sheet_between_the_calibrated_ones_reads_one():
    pattern = pattern_of()
    ref = ContrastReference(ROWS, COLS, pattern)
    pc = contrast(ref, sheet(4.4, 11.0, 0.09), 4.4, 11.0)
    assert np.nanmax(np.abs(np.log(pc.contrast))) < 1e-6
    # its error is the pattern's own misfit (no noise, a perfect fit): never below it
    np.testing.assert_allclose(pc.contrast_se[0], pattern.misfit, rtol=1e-9)


def test_the_pattern_is_looked_up_at_the_grasps_thickness_and_modulus():
    """The same forces read at another thickness keep the rim the pattern expects there."""
    ref = ContrastReference(ROWS, COLS, pattern_of())
    force = sheet(4.4, 11.0)
    right = contrast(ref, force, 4.4, 11.0).contrast[0]
    thicker = contrast(ref, force, 12.0, 11.0).contrast[0]
    assert np.nanmax(np.abs(np.log(right))) < 1e-6
    assert np.log(thicker[0, 0]) < -0.1  # a thicker sheet's rim carries more: this one's reads low there


def test_the_misfit_is_of_a_sheet_left_out():
    grid = GRID
    maps = [sheet(t, e) for t, e in grid]
    clean = pattern_of(grid, maps)
    assert np.allclose(clean.misfit, MISFIT_FLOOR)  # linear in the logs: interpolation is exact
    odd = [m.copy() for m in maps]
    odd[4][5, 3] *= 1.05  # a sheet with a hot taxel the others do not have (GRID[4] lies inside the grid)
    with_odd = pattern_of(grid, odd)
    assert with_odd.misfit[5, 3] > 0.01 and np.median(with_odd.misfit) < 0.005


def test_a_broad_lump_keeps_its_contrast_on_the_pattern():
    """A deep lump's bump is broad (sigma 2.5 taxels, 8 %): the pattern leaves it a level and a plane to
    feed; the rim fitted each hop (a factor per rim row and column) takes more of it."""
    d2 = (ROW - 8.3) ** 2 + (COL - 3.6) ** 2
    force = sheet(5.0, 8.0) * (1.0 + 0.08 * np.exp(-d2 / (2 * 2.5**2)))
    on_pattern = contrast(ContrastReference(ROWS, COLS, pattern_of()), force, 5.0, 8.0).contrast[0]
    fitted = contrast(ContrastReference(ROWS, COLS), force, 5.0, 8.0).contrast[0]
    peak = np.unravel_index(np.nanargmax(on_pattern), on_pattern.shape)
    assert abs(peak[0] - 8.3) <= 1 and abs(peak[1] - 3.6) <= 1
    # at the lump's centre: the pattern leaves most of its 8 % (the level takes a little), the fitted rim
    # hardly any (and the films' 1 % gain residue, which the pattern holds, is left in its map)
    assert on_pattern[8, 4] >= 1.055
    assert fitted[8, 4] < on_pattern[8, 4] - 0.03


def test_hops_the_pattern_does_not_describe_use_the_rim_fitted_each_hop():
    """The tissue's edge inside the jaw, an unmeasured thickness, an unread surface: the fitted rim."""
    ref = ContrastReference(ROWS, COLS, pattern_of())
    rim_only = ContrastReference(ROWS, COLS)
    contact = np.ones((ROWS, COLS), bool)
    contact[:, 6:] = False
    force = sheet(4.0, 10.0)
    force[:, 5] *= 0.7
    force[:, 4] *= 0.9
    force[~contact] = 0.0
    for t, e, c in ((4.0, 10.0, contact), (np.nan, 10.0, None), (4.0, np.nan, None)):
        got = contrast(ref, force, t, e, c)
        want = contrast(rim_only, force, t, e, c)
        np.testing.assert_allclose(got.contrast, want.contrast, rtol=1e-9)
        np.testing.assert_allclose(got.contrast_se, want.contrast_se, rtol=1e-9)


def test_a_thickness_gradients_curvature_is_not_a_contrast():
    """A rigid jaw on a sheet thickening along it squeezes it by a strain 1/(1 + g x / T): a plane in log
    and its square. The pattern's fit takes both."""
    x = (ROW - 7.5) / 7.5
    force = sheet(6.0, 10.0) / (1.0 + 0.4 * x)  # 4 mm to 10 mm along the jaw
    got = contrast(ContrastReference(ROWS, COLS, pattern_of()), force, 6.0, 10.0).contrast[0]
    assert np.nanmax(np.abs(np.log(got))) < 0.015


def test_the_normal_equations_with_a_pattern_are_the_direct_ones():
    ref = ContrastReference(ROWS, COLS, pattern_of())
    rng = np.random.default_rng(3)
    usable = rng.random((ROWS, COLS)) > 0.2
    x = ref.design(usable)
    w = rng.random((3, x.shape[0])) * usable.ravel()
    np.testing.assert_allclose(ref.normal(w, x), np.einsum("mt,tp,tq->mpq", w, x, x), rtol=1e-10, atol=1e-12)


@dataclasses.dataclass
class _Info:
    pitch_mm: float


@dataclasses.dataclass
class _Device:
    rows: int
    cols: int
    info: _Info
    hinge_mm: float | None = None


@pytest.mark.parametrize("device, why", [
    (_Device(16, 8, _Info(1.0)), None),
    (_Device(8, 16, _Info(1.0)), "16x8 face, this one is 8x16"),
    (_Device(16, 8, _Info(2.0)), "1 mm pitch, this face's is 2 mm"),
    (_Device(16, 8, _Info(1.0), 20.0), "measured with parallel jaws, this device has a hinge 20 mm"),
])
def test_a_pattern_is_used_only_on_the_face_it_was_measured_on(device, why):
    ref = contrast_reference_for(device, pattern_of())
    if why is None:
        assert ref.pattern is not None and "uniform pattern of 12 sheets" in ref.note
    else:
        assert ref.pattern is None and why in ref.note


@pytest.mark.parametrize("maps, match", [
    ([sheet(3.0, 3.0)] * 3, "at least 4 sheets"),
    ([sheet(t, e) for t, e in GRID[:3]] + [sheet(3.0, 3.0)[:8]], "differ in shape"),
    ([sheet(t, e) for t, e in GRID[:3]] + [np.where(ROW == 3, 0.0, sheet(3.0, 3.0))], "sheet 4: every taxel"),
])
def test_bad_sheets_are_one_line_errors(maps, match):
    with pytest.raises(InvalidValueError, match=match):
        UniformPattern.from_forces(maps, [3.0] * len(maps), [3.0] * len(maps), 1.0)
