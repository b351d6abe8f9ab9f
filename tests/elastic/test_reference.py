"""Tests of the independent elastic reference itself: the FE core and the taxel cell.

Each test says what a wrong answer would have looked like. Exact checks (patch tests, the
series spring, the outer-condition identity) are to rounding; limits are checked against closed
forms derived apart from the FE (the lam law, the membrane thin-layer limit, Lame's cylinder).
"""

import ast
from pathlib import Path

import numpy as np
import pytest

from tests.elastic import axisym
from tests.elastic.cell import (
    CellMesh,
    cell_geometry,
    cell_solution,
    lam_law_ratio,
    thin_layer_ratio,
)

NU = 0.49


def _column(integration="bbar", outer="free", nu=NU, modulus=5.0):
    """A graded column r < 2, 0 < z < 3 squeezed by 0.1 mm between frictionless plates."""
    r = axisym.graded_axis([(0.0, 0.3), (0.7, 0.01), (2.0, 0.2)], 0.3, 1.3)
    z = axisym.graded_axis([(0.0, 0.01), (3.0, 0.5)], 0.5, 1.4)
    mesh = axisym.Mesh(r, z)
    k = axisym.stiffness(mesh, modulus, nu, integration)
    face = 2 * mesh.node(np.arange(mesh.nr + 1), 0) + 1
    top = 2 * mesh.node(np.arange(mesh.nr + 1), mesh.nz) + 1
    side = 2 * mesh.node(mesh.nr, np.arange(mesh.nz + 1))
    prescribed = {int(2 * n): 0.0 for n in mesh.node(0, np.arange(mesh.nz + 1))}
    prescribed.update({int(d): 0.0 for d in face})
    prescribed.update({int(d): -0.1 for d in top})
    if outer == "confined":
        prescribed.update({int(d): 0.0 for d in side})
    u, reaction = axisym.solve(k, np.zeros(2 * mesh.n_nodes), prescribed)
    load, _ = axisym.edge_integrals(mesh.r)
    return mesh, u, reaction[face] / load, -reaction[top].sum(), side


def test_graded_axis_keeps_its_points_and_grows_smoothly():
    x = axisym.graded_axis([(0.0, 0.1), (0.3, 0.001), (2.0, 0.05)], 0.1, 1.2)
    assert x[0] == 0.0 and x[-1] == 2.0 and np.isclose(x, 0.3, atol=1e-15).any()
    h = np.diff(x)
    assert np.all(h > 0)
    assert h.min() < 0.0015 and h.max() <= 0.1 * 1.05
    assert np.all(h[1:] / h[:-1] < 1.3) and np.all(h[:-1] / h[1:] < 1.3)
    fine = axisym.graded_axis([(0.0, 0.1), (0.3, 0.001), (2.0, 0.05)], 0.1, 1.2, subdivide=3)
    assert len(fine) == 3 * (len(x) - 1) + 1 and np.isin(x, fine).all()


def test_uniaxial_patch_is_exact_on_a_graded_mesh():
    """Uniaxial stress: force pi R^2 E d / T, u_r = nu d r / T, and every nodal pressure
    E d / T. The one-point volumetric rule gets the force right but not the pressures."""
    mesh, u, pressure, force, side = _column()
    assert force == pytest.approx(np.pi * 4.0 * 5.0 * 0.1 / 3.0, rel=1e-12)
    assert np.allclose(u[side], NU * 0.1 / 3.0 * 2.0, rtol=1e-12)
    assert np.allclose(pressure, 5.0 * 0.1 / 3.0, rtol=1e-10)
    _, _, pressure_1pt, force_1pt, _ = _column("selective")
    assert force_1pt == pytest.approx(force, rel=1e-12)
    assert np.abs(pressure_1pt / (5.0 * 0.1 / 3.0) - 1).max() > 0.05


def test_confined_compression_is_exact():
    """u_r = 0 at the side: stiffer than uniaxial by (1 - nu) / ((1 + nu)(1 - 2 nu)) = 17.1."""
    _, _, pressure, force, _ = _column(outer="confined")
    factor = (1 - NU) / ((1 + NU) * (1 - 2 * NU))
    assert force == pytest.approx(np.pi * 4.0 * 5.0 * 0.1 / 3.0 * factor, rel=1e-11)
    assert np.allclose(pressure, factor * 5.0 * 0.1 / 3.0, rtol=1e-10)


def _lame_error(nu, integration):
    """Relative error of the bore's u_r for a thick cylinder 1 < r < 2 under internal pressure
    1 kPa, plane strain (u_z = 0 at both ends, frictionless), 8 elements across the wall."""
    mesh = axisym.Mesh(np.linspace(1.0, 2.0, 9), np.linspace(0.0, 0.5, 3))
    k = axisym.stiffness(mesh, 5.0, nu, integration)
    f = np.zeros(2 * mesh.n_nodes)
    lengths = np.zeros(len(mesh.z))  # each end node's share of the bore's height
    lengths[:-1] += np.diff(mesh.z) / 2
    lengths[1:] += np.diff(mesh.z) / 2
    f[2 * mesh.node(0, np.arange(mesh.nz + 1))] = 2 * np.pi * 1.0 * lengths
    ends = np.concatenate([mesh.node(np.arange(mesh.nr + 1), 0),
                           mesh.node(np.arange(mesh.nr + 1), mesh.nz)])
    u, _ = axisym.solve(k, f, {int(2 * n + 1): 0.0 for n in ends})
    exact = (1 + nu) / (5.0 * (4.0 - 1.0)) * ((1 - 2 * nu) + 4.0)
    return u[2 * mesh.node(0, 1)] / exact - 1


@pytest.mark.parametrize("nu", [0.3, 0.49, 0.499, 0.4999])
def test_no_locking_thick_cylinder(nu):
    """Lame's cylinder is the classic locking test: B-bar's error is the same at every nu."""
    assert abs(_lame_error(nu, "bbar")) < 2e-3


def test_full_integration_locks_so_the_cylinder_test_can_see_locking():
    errors = [abs(_lame_error(nu, "full")) for nu in (0.49, 0.499, 0.4999)]
    assert errors[0] > 0.02 and errors[2] > 0.5 and errors == sorted(errors)


def test_per_element_modulus_layers_in_series_at_nu_zero():
    """Two bonded layers (E 5 below, 50 above) at nu = 0: exactly springs in series."""
    mesh = axisym.Mesh(np.linspace(0, 1.0, 5), axisym.graded_axis([(0, 0.1), (1.0, 0.05),
                                                                   (3.0, 0.3)], 0.3, 1.3))
    _, zc = mesh.centroids()
    k = axisym.stiffness(mesh, np.where(zc < 1.0, 5.0, 50.0), 0.0)
    top = 2 * mesh.node(np.arange(mesh.nr + 1), mesh.nz) + 1
    fixed = {int(2 * n + 1): 0.0 for n in mesh.node(np.arange(mesh.nr + 1), 0)}
    fixed.update({int(2 * n): 0.0 for n in mesh.node(0, np.arange(mesh.nz + 1))})
    fixed.update({int(d): -0.1 for d in top})
    _, reaction = axisym.solve(k, np.zeros(2 * mesh.n_nodes), fixed)
    assert -reaction[top].sum() == pytest.approx(np.pi * 0.1 / (1.0 / 5.0 + 2.0 / 50.0),
                                                 rel=1e-12)


@pytest.mark.parametrize(("modulus", "thickness", "pitch"),
                         [(5.0, 1.0, 1.0), (35.0, 6.0, 3.0), (150.0, 2.0, 30.0)])
def test_series_spring_total_force(modulus, thickness, pitch):
    """(a) The pillar replaced by the annulus' support: pi b^2 d / (T / E + 1 / k_c)."""
    _, b = cell_geometry(pitch, 11.6)
    k_c = 24.0 / 2.6
    uniform = cell_solution(modulus, thickness, pitch, pillar="winkler")
    assert uniform.total_n * 1e3 == pytest.approx(
        np.pi * b**2 * 0.1 / (thickness / modulus + 1 / k_c), rel=5e-4)
    assert uniform.total_n * 1e3 == pytest.approx(
        np.pi * b**2 * 0.1 / (thickness / modulus + 1 / k_c), rel=1e-9)
    assert np.allclose(uniform.pressure_kpa, uniform.pressure_kpa.mean(), rtol=1e-8)
    confined = cell_solution(modulus, thickness, pitch, pillar="winkler", outer="confined")
    stiff = modulus * (1 - NU) / ((1 + NU) * (1 - 2 * NU))
    assert confined.total_n * 1e3 == pytest.approx(
        np.pi * b**2 * 0.1 / (thickness / stiff + 1 / k_c), rel=1e-9)


def test_forces_balance_and_scale_with_the_squeeze():
    r1 = cell_solution(35.0, 2.0, 10.0, squeeze_mm=0.1)
    r2 = cell_solution(35.0, 2.0, 10.0, squeeze_mm=0.3)
    assert r1.total_n == pytest.approx(r1.rigid_n + r1.annulus_n, rel=1e-9)
    assert r2.rigid_n == pytest.approx(3 * r1.rigid_n, rel=1e-9)
    assert r2.force_ratio == pytest.approx(r1.force_ratio, rel=1e-9)
    assert 0 < r1.force_ratio < 1
    # the face pressure profile integrates to the pillar's and the annulus' forces
    edge = np.flatnonzero(r1.r_mm == r1.pillar_radius_mm)
    assert len(edge) == 2
    pillar = slice(0, edge[0] + 1)
    annulus = slice(edge[1], None)
    assert axisym.profile_force(r1.r_mm[pillar], r1.pressure_kpa[pillar]) * 1e-3 == (
        pytest.approx(r1.rigid_n, rel=1e-9))
    assert axisym.profile_force(r1.r_mm[annulus], r1.pressure_kpa[annulus]) * 1e-3 == (
        pytest.approx(r1.annulus_n, rel=1e-9))
    assert r1.pressure_kpa.min() >= 0 and r1.pressure_kpa[edge[1]] == 0


def test_outer_condition_does_not_change_the_ratio():
    """Array (uniform free u_r) and confined (u_r = 0) differ by a uniform lateral strain with
    sigma_z = 0, which loads neither face: the ratio is identical, the forces are not."""
    for modulus, thickness, pitch in ((5.0, 6.0, 1.0), (35.0, 2.0, 100.0)):
        array = cell_solution(modulus, thickness, pitch)
        confined = cell_solution(modulus, thickness, pitch, outer="confined")
        assert confined.force_ratio == pytest.approx(array.force_ratio, rel=1e-8)
        assert confined.total_n > 1.5 * array.total_n


def test_ratio_depends_only_on_the_dimensionless_geometry():
    """Every length (T, p, T_c) times 7: the same ratio (the mesh is built relative)."""
    base = cell_solution(35.0, 2.0, 10.0)
    scaled = cell_solution(35.0, 14.0, 70.0, compliant_thickness_mm=7 * 2.6)
    assert scaled.force_ratio == pytest.approx(base.force_ratio, rel=1e-9)


def test_thin_layer_limit_closed_form_is_the_lam_law_at_nu_zero():
    for modulus, thickness in ((5.0, 1.0), (35.0, 2.0), (150.0, 8.0)):
        assert thin_layer_ratio(modulus, thickness, nu=0.0) == pytest.approx(
            lam_law_ratio(modulus, thickness), rel=1e-12)
        assert thin_layer_ratio(modulus, thickness, nu=NU) > 1.04 * lam_law_ratio(modulus,
                                                                                  thickness)
        # the outer-condition identity holds in the closed form too (derived apart)
        assert thin_layer_ratio(modulus, thickness, outer="confined") == pytest.approx(
            thin_layer_ratio(modulus, thickness), rel=1e-12)


@pytest.mark.parametrize("modulus", [5.0, 35.0, 150.0])
def test_thin_layer_limit_lam_law_at_nu_zero(modulus):
    """(b) T << a at nu = 0: the FE ratio tends to (1 + lam) / (1 + lam + A), its error
    halving with T / a (a boundary layer of width T at the pillar's edge), lam held fixed."""
    a, _ = cell_geometry(100.0, 11.6)
    errors = []
    for thickness in (a / 32, a / 64):
        fe = cell_solution(modulus, thickness, 100.0, nu=0.0,
                           compliant_thickness_mm=2.6 * thickness / 0.5)
        errors.append(fe.force_ratio / lam_law_ratio(modulus, 0.5) - 1)
    assert 0.4 < errors[1] / errors[0] < 0.6  # first order in T / a
    assert abs(2 * errors[1] - errors[0]) < 5e-4  # the extrapolated limit


@pytest.mark.parametrize("modulus", [5.0, 35.0, 150.0])
def test_thin_layer_limit_membrane_at_nu_049(modulus):
    """(b) T << a at nu = 0.49: the FE ratio tends to the membrane limit, not to the lam law,
    which is below it by 5-15 % (the layer's hoop restraint over the pillar)."""
    a, _ = cell_geometry(100.0, 11.6)
    errors = []
    for thickness in (a / 32, a / 64):
        fe = cell_solution(modulus, thickness, 100.0, compliant_thickness_mm=2.6 * thickness / 0.5)
        errors.append(fe.force_ratio / thin_layer_ratio(modulus, 0.5) - 1)
    assert 0.4 < errors[1] / errors[0] < 0.6  # first order in T / a
    assert abs(2 * errors[1] - errors[0]) < 5e-4  # the extrapolated limit
    assert fe.force_ratio > 1.04 * lam_law_ratio(modulus, 0.5)


@pytest.mark.slow
@pytest.mark.parametrize(("modulus", "thickness", "pitch"),
                         [(35.0, 2.0, 1.0), (35.0, 6.0, 10.0)])
def test_mesh_convergence_of_the_ratio(modulus, thickness, pitch):
    """(c) Nested refinement (every element halved, then quartered): the ratio converges at an
    observed order above 1.3, and the default mesh is within 0.2 % of the extrapolated value."""
    ratios = [cell_solution(modulus, thickness, pitch, mesh=CellMesh(subdivide=s)).force_ratio
              for s in (1, 2, 4)]
    d1, d2 = ratios[1] - ratios[0], ratios[2] - ratios[1]
    order = np.log2(d1 / d2)
    assert order > 1.3
    extrapolated = ratios[2] + d2 / (2**order - 1)
    assert abs(ratios[0] / extrapolated - 1) < 2e-3


def test_coarse_edge_grading_is_visibly_worse():
    """The edge grading matters: 40 elements per L at the edge is 0.2 % off where the default
    (1000) is 0.03 %, so the convergence test above can see a poorly resolved edge."""
    coarse = cell_solution(35.0, 2.0, 1.0, mesh=CellMesh(edge_divisions=40.0)).force_ratio
    default = cell_solution(35.0, 2.0, 1.0).force_ratio
    assert coarse / default - 1 > 1e-3


def test_documented_table_is_what_the_code_gives():
    """The table in tests/elastic/tables.py's docstring (force ratio at 1 mm pitch)."""
    assert cell_solution(5.0, 2.0, 1.0).force_ratio == pytest.approx(0.3267, abs=1e-4)
    assert cell_solution(35.0, 6.0, 1.0).force_ratio == pytest.approx(0.7310, abs=1e-4)
    assert cell_solution(150.0, 1.0, 1.0).force_ratio == pytest.approx(0.9185, abs=1e-4)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="thickness_mm must be positive"):
        cell_solution(35.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="Poisson"):
        cell_solution(35.0, 1.0, 1.0, nu=0.5)
    with pytest.raises(ValueError, match="unknown outer"):
        cell_solution(35.0, 1.0, 1.0, outer="periodic")


def test_the_reference_imports_nothing_of_the_project():
    """Independence: no module here imports sim, feedback, app or devices."""
    for path in Path(__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert name.split(".")[0] not in {"sim", "feedback", "app", "devices"}, (
                    f"{path.name} imports {name}")
