"""The pressure-contrast channel: a robust reference of uniform tissue's pattern, and the buried-lump alert.

Synthetic face pressures with the nuisances the reference must take out (a rim
that carries more, a wedge, the tissue's edge) and a lump it must not take out.
A plain least-squares reference (not robust) would pull the lump's contrast
towards 1; a reference without rim terms would flag the rim.
"""

import numpy as np
import pytest

from feedback.alerts import AlertContext, AlertMonitor, AlertSettings, HopInputs
from feedback.pressure_contrast import ContrastReference, pressure_contrast
from feedback.types import Flag

ROWS, COLS = 16, 8


def uniform_pattern(rim=1.6, second=1.2, wedge=0.5):
    """A uniform sheet's face pressure: rim and second ring heavier, a hinged jaw's wedge along the rows."""
    i, j = np.indices((ROWS, COLS))
    from_end, from_side = np.minimum(i, ROWS - 1 - i), np.minimum(j, COLS - 1 - j)
    ring = np.select([from_side == 0, from_side == 1], [rim, second], 1.0)
    ring = ring * np.select([from_end == 0, from_end == 1], [rim * 0.9, second], 1.0)
    return ring * (1.0 + wedge * (i - (ROWS - 1) / 2) / ROWS)


def bump(amplitude, centre, radius_mm):
    i, j = np.indices((ROWS, COLS))
    d2 = (i - centre[0]) ** 2 + (j - centre[1]) ** 2
    return 1.0 + (amplitude - 1.0) * np.exp(-d2 / (2 * radius_mm**2))


def contrast_of(force, contact=None, noise=0.0):
    contact = np.ones(force.shape, bool) if contact is None else contact
    return pressure_contrast(ContrastReference(ROWS, COLS), force[None], contact[None], noise)


@pytest.mark.parametrize("rim, second, wedge", [(1.0, 1.0, 0.0), (1.6, 1.2, 0.0), (2.0, 1.3, 0.5)])
def test_uniform_tissue_reads_one_whatever_the_rim_and_wedge(rim, second, wedge):
    force = 0.05 * uniform_pattern(rim, second, wedge)
    pc = contrast_of(force)
    # the wedge is a plane in log: a linear squeeze (1 + w x) leaves its curvature, under 1.5 % at +-25 %
    assert np.nanmax(np.abs(np.log(pc.contrast))) < 0.015
    assert (pc.contrast_se > 0).all()


def test_grasp_force_cancels():
    force = 0.05 * uniform_pattern() * bump(1.5, (7, 3.5), 1.5)
    a, b = contrast_of(force).contrast, contrast_of(7.3 * force).contrast
    np.testing.assert_allclose(a, b, rtol=1e-7)


def test_a_lump_keeps_its_contrast_and_its_place():
    force = 0.05 * uniform_pattern() * bump(1.5, (9, 3.5), 1.5)
    pc = contrast_of(force)
    peak = np.unravel_index(np.nanargmax(pc.contrast), pc.contrast.shape[1:])
    assert peak[0] == 9 and peak[1] in (3, 4)
    # robust: the lump is left out of its own reference (least squares would give about 1.3)
    assert pc.contrast[0][peak] == pytest.approx(1.5 * np.exp(-0.25 / (2 * 1.5**2)), rel=0.04)


def test_the_tissue_edge_inside_the_jaw_is_not_a_contrast():
    contact = np.ones((ROWS, COLS), bool)
    contact[:, 6:] = False  # the tissue ends two columns short of the jaw's side
    force = 0.05 * uniform_pattern()
    force[:, 5] *= 0.7  # a free edge bulges: its taxels carry less
    force[:, 4] *= 0.9
    force[~contact] = 0.0
    pc = contrast_of(force, contact)
    assert np.isnan(pc.contrast[0][~contact]).all()
    assert np.nanmax(np.abs(np.log(pc.contrast))) < 0.02


def test_noise_sets_the_floor_of_the_error():
    force = 0.05 * uniform_pattern()
    pc = contrast_of(force, noise=0.5e-3)
    assert np.nanmin(pc.contrast_se) >= 0.5e-3 / force.max() * 0.999


def test_too_little_contact_gives_no_reference():
    contact = np.zeros((ROWS, COLS), bool)
    contact[:3, :3] = True
    pc = contrast_of(0.05 * uniform_pattern(), contact)
    assert np.isnan(pc.contrast).all()


def test_hops_are_fitted_apart():
    forces = np.stack([0.05 * uniform_pattern(), 0.08 * uniform_pattern() * bump(1.6, (5, 2), 1.2)])
    both = pressure_contrast(ContrastReference(ROWS, COLS), forces, np.ones(forces.shape, bool), 0.0)
    for h in range(2):
        np.testing.assert_allclose(both.contrast[h], contrast_of(forces[h]).contrast[0], rtol=1e-7)


# ------------------------------------------------------------------ the alert

CTX = AlertContext(hop_s=0.025, pitch_mm=1.0, hardest_class=3, hardest_name="hard", modulus_range_kpa=(1.0, 200.0))


def hops_of(force, modulus, k=40):
    force = np.broadcast_to(force, (k, ROWS, COLS)).copy()
    pc = pressure_contrast(ContrastReference(ROWS, COLS), force, np.ones(force.shape, bool), 1e-5)
    mod = np.broadcast_to(modulus, (k, ROWS, COLS)).astype(float)
    flag = np.where(np.isfinite(mod), int(Flag.OK), int(Flag.NO_READING)).astype(np.int8)
    t = 0.025 * np.arange(1, k + 1)
    return HopInputs(t, t + 100.0, force.sum(axis=(1, 2)), force, np.ones(force.shape, bool), mod, mod * 0.95,
                     flag, np.zeros(force.shape, np.int8), pc.contrast, pc.contrast_se)


def edges(updates, kind):
    return [e for u in updates for e in u.edges if e.kind == kind]


def test_buried_lump_under_an_ordinary_surface_is_raised_where_it_is():
    force = 0.05 * uniform_pattern() * bump(1.4, (10, 4), 1.5)
    monitor = AlertMonitor(AlertSettings(), CTX)
    got = edges(monitor.update(hops_of(force, np.full((ROWS, COLS), 6.0))), "buried_lump")
    assert [e.state.value for e in got] == ["raised"]
    assert "ordinary surface (6.0 kPa" in got[0].message
    rows = [r for r, _ in got[0].taxels]
    assert min(rows) <= 10 <= max(rows)
    assert not edges(monitor.update(hops_of(force, np.full((ROWS, COLS), 6.0))), "stiff_spot")


def test_a_stiff_surface_is_the_stiff_spot_not_a_buried_lump():
    force = 0.05 * uniform_pattern() * bump(1.4, (10, 4), 1.5)
    modulus = np.where(bump(2.0, (10, 4), 1.5) > 1.5, 60.0, 6.0)
    monitor = AlertMonitor(AlertSettings(), CTX)
    updates = monitor.update(hops_of(force, modulus))
    assert edges(updates, "stiff_spot")
    assert not edges(updates, "buried_lump")


def test_uniform_tissue_with_a_wedge_raises_no_lump():
    monitor = AlertMonitor(AlertSettings(), CTX)
    updates = monitor.update(hops_of(0.05 * uniform_pattern(2.0, 1.3, 0.9), np.full((ROWS, COLS), 6.0), k=400))
    assert not edges(updates, "buried_lump")


def test_buried_lump_clears_with_hysteresis():
    force = 0.05 * uniform_pattern() * bump(1.4, (10, 4), 1.5)
    monitor = AlertMonitor(AlertSettings(), CTX)
    monitor.update(hops_of(force, np.full((ROWS, COLS), 6.0)))
    # the lump fades to 1.14x: below z_on (5 x the fitted rim's 0.03 in log: 1.16x), above z_off (1.09x),
    # it stays
    assert not edges(monitor.update(hops_of(0.05 * uniform_pattern() * bump(1.14, (10, 4), 1.5),
                                            np.full((ROWS, COLS), 6.0))), "buried_lump")
    gone = edges(monitor.update(hops_of(0.05 * uniform_pattern(), np.full((ROWS, COLS), 6.0))), "buried_lump")
    assert [e.state.value for e in gone] == ["cleared"]


@pytest.mark.parametrize("shape", [(16, 8), (5, 3), (64, 64), (7, 12)])
def test_the_normal_equations_from_row_and_column_sums_are_the_direct_ones(shape):
    rng = np.random.default_rng(3)
    ref = ContrastReference(*shape)
    usable = rng.random(shape) > 0.2
    x = ref.design(usable)
    w = rng.random((3, x.shape[0])) * usable.ravel()
    direct = np.einsum("mt,tp,tq->mpq", w, x, x)
    np.testing.assert_allclose(ref.normal(w, x), direct, rtol=1e-10, atol=1e-12)
