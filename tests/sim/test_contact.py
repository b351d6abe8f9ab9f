"""The contact model: the taxel cell and the 3D layer, each against what must hold whatever the method.

The paper's law (the rigid-indenter closed form, lam = E T_c/(E_c T)) appears
here only as a limit to reach; the simulator never uses it. The comparison with
an elastic solution written apart from sim/ is tests/elastic.
"""

import numpy as np
import pytest

from sim.cell import layer_mode_stiffness, solve_cell
from sim.contact import FaceGeometry, JawContact
from sim.layer import element_stiffness
from sim.phantoms import parse_phantom

A, EC, TC = 11.6, 24.0, 2.6
KC = EC / TC
FACE = FaceGeometry(16, 8, 1.0, A, EC, TC)


def lam_law(modulus, thickness):
    lam = modulus * TC / (EC * thickness)
    return (1 + lam) / (1 + lam + A)


def ratio(modulus, thickness, pitch, **kw):
    return float(solve_cell(modulus, thickness, pitch, A, KC, **kw).force_ratio)


def test_the_cell_converges_as_modes_and_basis_grow():
    got = [ratio(35.0, 3.0, 1.0, modes=n, basis=m) for n, m in ((300, 12), (600, 16), (1200, 24), (2400, 32))]
    steps = np.abs(np.diff(got))
    assert steps[-1] < steps[0] and steps[-1] < 5e-4 * got[-1]


def test_the_cell_spans_from_the_annulus_share_to_the_pillar_alone():
    e = np.geomspace(1e-4, 1e5, 60)
    fr = solve_cell(e, 3.0, 1.0, A, KC).force_ratio
    assert np.all(np.diff(fr) > 0)
    assert fr[0] == pytest.approx(1 / (1 + A), rel=0.01)  # tissue far softer than the annulus: area shares
    assert fr[-1] > 0.999  # tissue far stiffer: the rigid pillar carries it all


@pytest.mark.parametrize("modulus", [5.0, 35.0, 150.0])
def test_at_one_mm_pitch_the_ratio_does_not_depend_on_thickness(modulus):
    # the pillars' pattern decays within ~pitch/7 of the face: 2 mm and 6 mm of tissue look the same
    assert ratio(modulus, 2.0, 1.0) / ratio(modulus, 6.0, 1.0) == pytest.approx(1.0, abs=2e-3)
    assert ratio(modulus, 6.0, 1.0) > 2 * lam_law(modulus, 6.0)  # and it is not the paper's law


def thin_layer(modulus, thickness, nu):
    """Pillars far wider than the tissue: each region's tissue in a uniform state, the regions coupled
    only in the plane. The mean compression sees E; a difference between the regions sees E/(1 - nu^2)
    (in-plane stresses of the continuous layer; docs/simulator.md). Compressions positive, d = 1."""
    f = 1 / (1 + A)  # the pillar's share of the cell's area
    e_diff = modulus / (1 - nu**2)
    w = (modulus / thickness) / (KC + (f * e_diff + (1 - f) * modulus) / thickness)  # annulus sinking
    annulus = KC * w
    pillar = annulus + e_diff * w / thickness
    return f * pillar / (f * pillar + (1 - f) * annulus)


def test_the_papers_law_is_the_limit_of_pillars_large_against_the_tissue():
    # pillars 85 mm across under 1-2 mm of tissue: without Poisson coupling (nu = 0) each column of
    # tissue is a spring E/T, the paper's model; near-incompressible tissue couples the columns in
    # the plane and the law holds with E/(1 - nu^2) for the difference between pillar and annulus
    for modulus in (5.0, 35.0, 150.0):
        for t in (1.0, 2.0):
            assert thin_layer(modulus, t, 0.0) == pytest.approx(lam_law(modulus, t), rel=1e-12)
            assert ratio(modulus, t, 300.0, nu=0.0) == pytest.approx(lam_law(modulus, t), rel=0.01)
            assert ratio(modulus, t, 300.0) == pytest.approx(thin_layer(modulus, t, 0.49), rel=0.01)
    # and the thickness dependence grows with the pitch towards the law's (1.620 at 35 kPa)
    t2_t6 = [ratio(35.0, 2.0, p) / ratio(35.0, 6.0, p) for p in (1.0, 3.0, 10.0, 30.0, 100.0)]
    assert np.all(np.diff(t2_t6) > 0)
    assert t2_t6[-1] == pytest.approx(lam_law(35.0, 2.0) / lam_law(35.0, 6.0), rel=0.01)


def test_the_cells_column_is_the_layer_in_series_with_its_face():
    sol = solve_cell(np.array([5.0, 50.0]), 4.0, 1.0, A, KC)
    series = 1.0 / (4.0 / np.array([5.0, 50.0]) + 1.0 / sol.face_kpa_per_mm)
    np.testing.assert_allclose(sol.column_kpa_per_mm, series, rtol=1e-9)


def test_the_layer_kernel_reaches_the_half_space_and_the_thin_layer():
    k = np.array([1e-4, 50.0])
    s = layer_mode_stiffness(10.0, 2.0, k, nu=0.3)
    assert s[1] == pytest.approx(10.0 * 50.0 / (2 * (1 - 0.09)), rel=1e-9)  # E* k / 2
    assert s[0] == pytest.approx(10.0 / ((1 - 0.09) * 2.0), rel=1e-6)  # plane strain column E/((1-nu^2) T)


def test_an_element_has_no_energy_in_rigid_motion_and_reproduces_uniaxial_stress():
    k = element_stiffness(np.array([[0.5, 0.25, 0.75]]), nu=0.49)[0]
    corners = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                        [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]) * [0.5, 0.25, 0.75]
    for mode in (np.tile([1.0, 0, 0], 8), np.tile([0, 0, 1.0], 8),
                 np.column_stack([-corners[:, 1], corners[:, 0], 0 * corners[:, 0]]).ravel()):
        assert np.abs(k @ mode).max() < 1e-12
    # uniaxial stress: u_z = -eps z, u_x = nu eps x, u_y = nu eps y: energy E eps^2 V / 2
    eps, nu = 1e-3, 0.49
    u = np.column_stack([nu * eps * corners[:, 0], nu * eps * corners[:, 1], -eps * corners[:, 2]]).ravel()
    assert 0.5 * u @ k @ u == pytest.approx(0.5 * eps**2 * (8 * 0.5 * 0.25 * 0.75), rel=1e-9)


def _sheet(modulus, thickness, size=(60.0, 30.0), **extra):
    return parse_phantom({"name": "s", "thickness_mm": thickness, "size_mm": list(size),
                          "modulus_kpa": modulus, **extra})


def test_a_sheet_the_size_of_the_jaw_is_in_uniaxial_stress():
    # nothing beyond the jaw to hold it back: every column is the layer (E/T) in series with its face
    jaw = _sheet(20.0, 3.0, size=(16.0, 8.0))
    sol = JawContact(jaw, FACE, (8.0, 4.0)).solve()
    face = solve_cell(20.0, 3.0, 1.0, A, KC)
    np.testing.assert_allclose(sol.total_n_per_mm, face.column_kpa_per_mm * 1e-3, rtol=2e-3)
    np.testing.assert_allclose(sol.force_ratio, face.force_ratio, rtol=1e-4)  # the cell's table


def test_tissue_beyond_the_jaw_loads_its_rim_and_the_loads_are_symmetric():
    sol = JawContact(_sheet(20.0, 3.0), FACE, (30.0, 15.0)).solve()
    total = sol.total_n_per_mm
    np.testing.assert_allclose(total, total[::-1], rtol=1e-6)
    np.testing.assert_allclose(total, total[:, ::-1], rtol=1e-6)
    assert total[0, 0] > total[0, 3] > total[7, 3]
    assert sol.unit_loads()[..., 1].sum() == pytest.approx(1.0)


def test_a_buried_lump_raises_the_total_force_over_it_but_not_the_ratio():
    lump = {"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0, "modulus_kpa": 60.0}
    plain = JawContact(_sheet(6.0, 8.0), FACE, (30.0, 15.0)).solve()
    deep = JawContact(_sheet(6.0, 8.0, inclusions=[{**lump, "depth_mm": 2.0, "height_mm": 3.0}]),
                      FACE, (30.0, 15.0)).solve()
    surface = JawContact(_sheet(6.0, 8.0, inclusions=[{**lump, "height_mm": 3.0}]), FACE, (30.0, 15.0)).solve()
    centre = np.s_[7:9, 3:5]
    contrast = (deep.unit_loads()[..., 1] / plain.unit_loads()[..., 1])[centre].mean()
    assert contrast > 1.3  # the total-force film feels the lump 2 mm below the face
    np.testing.assert_allclose(deep.force_ratio[centre], plain.force_ratio[centre], rtol=1e-6)
    assert surface.force_ratio[centre].mean() > 1.5 * plain.force_ratio[centre].mean()  # at the face it does


def test_the_papers_samples_come_in_table_3_order():
    # the paper's prototype: one taxel, rigid cylinder r = 1.4 mm, A = 11.6, 3 mm samples
    pitch = float(np.sqrt(np.pi * 1.4**2 * (1 + A)))
    moduli = {1: 112.15, 2: 17.5, 3: 30.2, 4: 34.5, 5: 26.8, 6: 102.59}  # the shipped rubber-sample files
    fr = {k: ratio(e, 3.0, pitch) for k, e in moduli.items()}
    assert sorted(fr, key=fr.get, reverse=True) == [1, 6, 4, 3, 5, 2]  # Table 3's order
