"""The 2D sensor model against closed forms, equilibrium, limits and an independent solution."""

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from devices.errors import InvalidValueError
from feedback.model import (
    beam_stiffness,
    foundation_stiffness,
    load_vector,
    rigid_force_ratio,
    solve_sensor,
)

A_PAPER = 11.6


# ----------------------------------------------------------------------------- element matrices


def eq3_shape_functions(h):
    """The paper's Eq. 3 Hermite cubics on an element of length h, as polynomials in x."""
    x = Polynomial([0.0, 1.0])
    return [
        (2 * x**3 - 3 * x**2 * h + h**3) / h**3,
        (x**3 * h - 2 * x**2 * h**2 + x * h**3) / h**3,
        (-2 * x**3 + 3 * x**2 * h) / h**3,
        (x**3 * h - x**2 * h**2) / h**3,
    ]


def gauss(f, h, points=6):
    """Integral of f over [0, h] by Gauss-Legendre quadrature (exact for degree <= 11)."""
    t, w = np.polynomial.legendre.leggauss(points)
    x = 0.5 * h * (t + 1)
    return 0.5 * h * sum(wi * f(xi) for xi, wi in zip(x, w, strict=True))


@pytest.mark.parametrize("h", [1.0, 0.37, 2.5])
def test_element_matrices_equal_integrals_of_eq3(h):
    n = eq3_shape_functions(h)
    b = [ni.deriv(2) for ni in n]
    kb = np.array([[gauss(bi * bj, h) for bj in b] for bi in b])
    kf = np.array([[gauss(ni * nj, h) for nj in n] for ni in n])
    f = np.array([gauss(ni, h) for ni in n])
    np.testing.assert_allclose(beam_stiffness(h), kb, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(foundation_stiffness(h), kf, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(load_vector(h), f, rtol=1e-12, atol=1e-15)


def test_element_matrices_closed_forms_with_the_papers_typos_fixed():
    h = 0.7
    kb = beam_stiffness(h) * h**3
    assert kb[1, 2] == pytest.approx(-6 * h) and kb[2, 1] == pytest.approx(-6 * h)  # Eq. 14: -6L, not -6L^2
    kf = foundation_stiffness(h)
    expected = [13 * h / 35, 11 * h**2 / 210, 9 * h / 70, -13 * h**2 / 420, h**3 / 105, -(h**3) / 140]
    got = [kf[0, 0], kf[0, 1], kf[0, 2], kf[0, 3], kf[1, 1], kf[1, 3]]
    np.testing.assert_allclose(got, expected, rtol=1e-13)  # Eq. 15 with its powers of L restored
    np.testing.assert_allclose(load_vector(h), h / 12 * np.array([6, h, 6, -h]))  # Eq. 16: +6
    assert np.allclose(beam_stiffness(h) @ [1, 0, 1, 0], 0)  # rigid translation costs no energy
    assert np.allclose(beam_stiffness(h) @ [0, 1, h, 1], 0)  # nor a rigid rotation


# ----------------------------------------------------------------------------- reference solution


def closed_form(lam, area_ratio, kappa):
    """Piecewise closed-form solution of the two-region beam on an elastic foundation.

    Dimensionless (x in L, w in P/k): w''''/kappa + k_i w = 1 with k_1 = 1,
    k_2 = A/(1 + lam). Per region (local coordinate xi in [0, 1]),
    w = 1/k_i + e^{b xi}(C1 cos b xi + C2 sin b xi) + e^{-b xi}(C3 cos b xi + C4 sin b xi),
    b_i = (k_i kappa/4)^(1/4), written as Re/Im of exp(r xi), r = (+-1 + i) b_i.
    Conditions: w' = w''' = 0 at the centre, w'' = w''' = 0 at the free edge, w, w',
    w'', w''' continuous at x = 1: an 8x8 linear system. Returns the force ratio and
    the total reaction (which must be 2, the applied load over 2L).
    """
    k = np.array([1.0, area_ratio / (1.0 + lam)])
    roots = [np.array([(1 + 1j) * bi, (-1 + 1j) * bi]) for bi in (k * kappa / 4.0) ** 0.25]

    def basis(region, xi, order):
        z = roots[region] ** order * np.exp(roots[region] * xi)
        return np.array([z[0].real, z[0].imag, z[1].real, z[1].imag])

    m = np.zeros((8, 8))
    rhs = np.zeros(8)
    m[0, :4], m[1, :4] = basis(0, 0.0, 1), basis(0, 0.0, 3)
    m[2, 4:], m[3, 4:] = basis(1, 1.0, 2), basis(1, 1.0, 3)
    for order in range(4):
        m[4 + order, :4] = basis(0, 1.0, order)
        m[4 + order, 4:] = -basis(1, 0.0, order)
    rhs[4] = 1.0 / k[1] - 1.0 / k[0]
    c = np.linalg.solve(m, rhs)

    def reaction(region, cc):
        z = (np.exp(roots[region]) - 1.0) / roots[region]  # integral of exp(r xi) over [0, 1]
        return k[region] * (1.0 / k[region] + cc @ [z[0].real, z[0].imag, z[1].real, z[1].imag])

    r1, r2 = reaction(0, c[:4]), reaction(1, c[4:])
    return r1 / (r1 + r2), r1 + r2


@pytest.mark.parametrize("kappa, area_ratio, n", [
    (k, a, None) for k in (0.01, 0.57, 3.0, 30.0, 100.0) for a in (2.0, A_PAPER)
] + [(0.57, 40.0, None), (30.0, 40.0, None), (100.0, 40.0, 32), (1000.0, A_PAPER, 48)])
def test_agrees_with_the_closed_form_solution(kappa, area_ratio, n):
    """Default mesh to 1e-6 while kappa*A <= ~1200 (beyond, refine: the docs' table)."""
    lam = np.array([0.0, 0.3, 1.0, 3.0, 10.0, 100.0])
    sol = solve_sensor(lam, area_ratio, kappa, *([n] if n else []))
    for i, lm in enumerate(lam):
        fr, total = closed_form(lm, area_ratio, kappa)
        assert total == pytest.approx(2.0, rel=1e-10)
        assert sol.force_ratio[i] == pytest.approx(fr, abs=1e-6)


def test_closed_form_reference_is_right_in_its_limits():
    assert closed_form(1.0, A_PAPER, 1e-6)[0] == pytest.approx(rigid_force_ratio(1.0, A_PAPER), abs=1e-6)
    # kappa -> infinity: no bending stiffness, each point carries its own load: FR -> 1/2.
    gaps = [abs(closed_form(1.0, A_PAPER, k)[0] - 0.5) for k in (1e2, 1e4, 1e6, 1e8)]
    assert all(a > b for a, b in zip(gaps, gaps[1:], strict=False)) and gaps[-1] < 3e-3


def test_mesh_convergence_is_fourth_order():
    lam, kappa = 1.0, 10.0
    exact = closed_form(lam, A_PAPER, kappa)[0]
    ns = [1, 2, 4, 8, 16]
    err = np.array([abs(solve_sensor([lam], A_PAPER, kappa, n).force_ratio[0] - exact) for n in ns])
    assert np.all(np.diff(err) < 0)
    rates = np.log2(err[:-1] / err[1:])
    assert np.all(rates[1:] > 3.5), rates
    assert err[-1] < 1e-6


# ----------------------------------------------------------------------------- equilibrium, limits


def hermite_integral(sol):
    """Integral of w over each region, from the solution's nodal deflections and slopes."""
    n = sol.elements_per_region
    h = 1.0 / n
    f = load_vector(h)
    per_element = (sol.deflection[:, :-1] * f[0] + sol.slope[:, :-1] * f[1]
                   + sol.deflection[:, 1:] * f[2] + sol.slope[:, 1:] * f[3])
    return per_element[:, :n].sum(axis=1), per_element[:, n:].sum(axis=1)


@pytest.mark.parametrize("kappa", [0.0, 0.1, 5.0, 500.0])
def test_reactions_balance_the_applied_load(kappa):
    lam = np.geomspace(1e-3, 1e3, 25)
    sol = solve_sensor(lam, A_PAPER, kappa, 8)
    np.testing.assert_allclose(sol.rigid_reaction + sol.compliant_reaction, 1.0, rtol=1e-12)
    np.testing.assert_allclose(sol.force_ratio, sol.rigid_reaction, rtol=0)
    w1, w2 = hermite_integral(sol)
    k2 = A_PAPER / (1 + lam)
    total = 1.0 * w1 + k2 * w2  # un-normalised reaction, recomputed from the deflection
    np.testing.assert_allclose(total, 2.0, rtol=1e-12)  # applied load: P over 2L, in P*L
    np.testing.assert_allclose(w1 / total, sol.force_ratio, rtol=1e-12)


def test_kappa_to_zero_converges_to_the_rigid_closed_form():
    lam = np.array([0.0, 0.5, 2.0, 20.0])
    rigid = (1 + lam) / (1 + lam + A_PAPER)
    np.testing.assert_allclose(solve_sensor(lam, A_PAPER, 0.0).force_ratio, rigid, rtol=1e-14)
    kappas = (1e-1, 1e-2, 1e-3, 1e-4, 1e-6)
    errs = np.array([np.max(np.abs(solve_sensor(lam, A_PAPER, k).force_ratio - rigid)) for k in kappas])
    np.testing.assert_allclose(errs / kappas, errs[-1] / kappas[-1], rtol=0.2)  # error ~ kappa
    assert errs[-1] < 1e-6


@pytest.mark.parametrize("kappa", [0.0, 0.57, 10.0])
def test_force_ratio_rises_to_one_as_lam_grows(kappa):
    lam = np.geomspace(1e-3, 1e6, 60)
    fr = solve_sensor(lam, A_PAPER, kappa).force_ratio
    assert np.all(np.diff(fr) > 0)
    assert fr[-1] > 0.9999


def test_rigid_limit_at_lam_zero_is_one_over_one_plus_a():
    for a in (1.0, A_PAPER, 30.0):
        assert solve_sensor([1e-9], a, 0.0).force_ratio[0] == pytest.approx(1 / (1 + a), rel=1e-8)


@pytest.mark.parametrize("kappa", [0.0, 0.57])
def test_larger_area_ratio_gives_wider_variation(kappa):
    lam = np.geomspace(1e-3, 1e4, 40)
    spans = [np.ptp(solve_sensor(lam, a, kappa).force_ratio) for a in (1.0, 4.0, A_PAPER, 30.0)]
    assert all(a < b for a, b in zip(spans, spans[1:], strict=False))


def test_deflection_profile():
    rigid = solve_sensor([1.0], A_PAPER, 0.0)
    assert np.ptp(rigid.deflection) == 0
    flexible = solve_sensor([1.0], A_PAPER, 5.0)
    assert flexible.slope[0, 0] == 0.0  # symmetry
    # Region 2's foundation is A/(1 + lam) times stiffer per unit length (it stands for
    # A times the area), so the beam sags over the rigid cylinder and rises outside.
    assert flexible.deflection[0, 0] > flexible.deflection[0, -1]
    assert np.all(np.diff(flexible.deflection[0]) <= 0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(lam=[-1.0]), "lam"),
    (dict(lam=[np.nan]), "lam"),
    (dict(lam=[[1.0]]), "lam"),
    (dict(lam=[1.0], area_ratio=0.0), "area_ratio"),
    (dict(lam=[1.0], flexibility=-1.0), "flexibility"),
    (dict(lam=[1.0], elements_per_region=0), "elements_per_region"),
    (dict(lam=[1.0], flexibility=1.0, elements_per_region=10**14), "elements_per_region"),
])
def test_bad_parameters_name_the_argument(kwargs, name):
    with pytest.raises(InvalidValueError, match=name):
        solve_sensor(**kwargs)


@pytest.mark.parametrize("kappa", [1e-320, 1e-300, 1e-16])
def test_vanishing_flexibility_is_the_rigid_limit_not_nan(kappa):
    sol = solve_sensor([0.0, 1.0, 100.0], 11.6, kappa)
    np.testing.assert_allclose(sol.force_ratio, rigid_force_ratio(sol.lam, 11.6), rtol=1e-12)


def test_long_lam_vectors_are_solved_in_slices_with_the_same_answer(monkeypatch):
    """A long lam vector is solved slice by slice (bounded memory); slicing changes nothing."""
    import feedback.model as model

    lam = np.geomspace(1e-3, 1e3, 37)
    whole = solve_sensor(lam, 11.6, 2.0, 4)
    monkeypatch.setattr(model, "SOLVE_FLOATS", 5 * 18 * 18)  # 5 lam per slice at n = 4 (ndof 18)
    sliced = model.solve_sensor(lam, 11.6, 2.0, 4)
    np.testing.assert_array_equal(sliced.force_ratio, whole.force_ratio)
    np.testing.assert_array_equal(sliced.deflection, whole.deflection)
