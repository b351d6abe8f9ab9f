"""The paper's 2D sensor model (Section 3.1), derived again and solved right.

The sensed object is an Euler-Bernoulli beam on a two-region Winkler foundation,
taken as a half-section by symmetry: region 1 (0 <= x <= L) lies over the rigid
cylinder, region 2 (L <= x <= 2L) over the compliant annulus. Per Eqs. 18-22,
with lam = E_s*T_c/(E_c*T_s) and A = A_c/A_r, the foundation moduli are

    k1 = k,        k2 = k * A / (1 + lam).

Everything is solved in dimensionless form: x in units of L, deflection in units
of P/k (P the uniform load per unit length), and the beam's flexibility on its
foundation is kappa = k*L**4/(E*I). kappa -> 0 is a rigid indenter (uniform
deflection), whose force ratio is (1 + lam)/(1 + lam + A) in closed form.

Boundary conditions: symmetry at x = 0 (zero slope, zero shear), free at x = 2L
(zero moment, zero shear). Zero shear and zero moment are natural conditions of
the weak form, so only the slope at the centre is constrained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError

DEFAULT_ELEMENTS_PER_REGION = 16
# The dense solve holds (4n+2)^2 floats per lam; rounding dominates the error beyond
# n = 64 (docs/model.md, mesh convergence), so more elements buy only memory.
MAX_ELEMENTS_PER_REGION = 256
# Below this kappa the beam is rigid to rounding (the FE answer is the closed form to
# ~1e-12 at kappa = 1e-12), and 1/kappa overflows for denormal kappa: solve it as rigid.
RIGID_BELOW_FLEXIBILITY = 1e-15
SOLVE_FLOATS = 1 << 23  # floats of stacked systems solved at once (64 MB)
MODEL_VERSION = "palpate-2d-winkler-1"


def beam_stiffness(h: float) -> np.ndarray:
    """Hermite-cubic beam stiffness per unit EI, integral of B^T B over an element of length h.

    Dofs are (v1, theta1, v2, theta2). The paper's Eq. 14 prints -6L^2 where -6L belongs.
    """
    return (
        np.array(
            [
                [12.0, 6 * h, -12.0, 6 * h],
                [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                [-12.0, -6 * h, 12.0, -6 * h],
                [6 * h, 2 * h * h, -6 * h, 4 * h * h],
            ]
        )
        / h**3
    )


def foundation_stiffness(h: float) -> np.ndarray:
    """Consistent Winkler foundation matrix per unit k_f, integral of N N^T over an element.

    The paper's Eq. 15 drops a power of L from every entry coupling a slope dof.
    """
    return (
        np.array(
            [
                [156.0, 22 * h, 54.0, -13 * h],
                [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                [54.0, 13 * h, 156.0, -22 * h],
                [-13 * h, -3 * h * h, -22 * h, 4 * h * h],
            ]
        )
        * h
        / 420.0
    )


def load_vector(h: float) -> np.ndarray:
    """Consistent load vector per unit uniform load, integral of N over an element.

    The paper's Eq. 16 prints -6 where +6 belongs: a downward load on a foundation
    pushes both nodes the same way as it pushes the beam.
    """
    return np.array([6.0, h, 6.0, -h]) * h / 12.0


def rigid_force_ratio(lam, area_ratio: float) -> np.ndarray:
    """Closed-form force ratio of a rigid indenter (kappa = 0): (1 + lam)/(1 + lam + A)."""
    lam = np.asarray(lam, dtype=float)
    return (1.0 + lam) / (1.0 + lam + area_ratio)


@dataclass(frozen=True)
class SensorSolution:
    """Solution of the 2D model for a vector of lam.

    Reactions are normalised by the total applied load, so
    ``rigid_reaction + compliant_reaction == 1`` and ``force_ratio == rigid_reaction``.
    ``x`` is in units of L (0 = centre, 1 = rim of the rigid cylinder, 2 = outer edge);
    ``deflection`` has shape ``(len(lam), len(x))`` in units of P/k.
    """

    lam: np.ndarray
    area_ratio: float
    flexibility: float
    elements_per_region: int
    force_ratio: np.ndarray
    rigid_reaction: np.ndarray
    compliant_reaction: np.ndarray
    x: np.ndarray
    deflection: np.ndarray
    slope: np.ndarray


def _check_parameters(lam, area_ratio, flexibility, elements_per_region) -> np.ndarray:
    lam = np.atleast_1d(np.asarray(lam, dtype=float))
    if lam.ndim != 1:
        raise InvalidValueError(f"lam must be a scalar or a 1-D array, got shape {lam.shape}")
    if not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise InvalidValueError("lam must be finite and >= 0")
    if not (np.isfinite(area_ratio) and area_ratio > 0):
        raise InvalidValueError(f"area_ratio must be positive and finite, got {area_ratio!r}")
    if not (np.isfinite(flexibility) and flexibility >= 0):
        raise InvalidValueError(f"flexibility must be finite and >= 0, got {flexibility!r}")
    if not (isinstance(elements_per_region, int | np.integer)
            and 1 <= elements_per_region <= MAX_ELEMENTS_PER_REGION):
        raise InvalidValueError(
            f"elements_per_region must be an integer in 1..{MAX_ELEMENTS_PER_REGION}, "
            f"got {elements_per_region!r}"
        )
    return lam


def solve_sensor(
    lam,
    area_ratio: float = 11.6,
    flexibility: float = 0.0,
    elements_per_region: int = DEFAULT_ELEMENTS_PER_REGION,
) -> SensorSolution:
    """Solve the 2D model for each lam (vectorised) and return reactions and deflection.

    ``flexibility`` is kappa = k*L**4/(E*I); 0 gives the rigid-indenter closed form.
    """
    lam = _check_parameters(lam, area_ratio, flexibility, elements_per_region)
    n = int(elements_per_region)
    nodes = 2 * n + 1
    x = np.linspace(0.0, 2.0, nodes)
    k2 = area_ratio / (1.0 + lam)

    if flexibility < RIGID_BELOW_FLEXIBILITY:
        w_uniform = 2.0 / (1.0 + k2)  # k1*w*L + k2*w*L = 2 P L in units of P/k
        deflection = np.repeat(w_uniform[:, None], nodes, axis=1)
        slope = np.zeros_like(deflection)
        rigid = w_uniform * 1.0
        compliant = w_uniform * k2
    else:
        h = 1.0 / n
        ndof = 2 * nodes
        kb = beam_stiffness(h) / flexibility
        kf = foundation_stiffness(h)
        k_beam = np.zeros((ndof, ndof))
        k_region1 = np.zeros((ndof, ndof))
        k_region2 = np.zeros((ndof, ndof))
        load = np.zeros(ndof)
        fe = load_vector(h)
        for e in range(2 * n):
            d = slice(2 * e, 2 * e + 4)
            k_beam[d, d] += kb
            (k_region1 if e < n else k_region2)[d, d] += kf
            load[d] += fe
        free = np.arange(ndof) != 1  # symmetry: zero slope at the centre
        sub = np.ix_(free, free)
        # Equilibrium row: the sum of the deflection rows, built from the foundation
        # alone (the beam's rows sum to zero exactly: a rigid translation bends
        # nothing). It replaces the centre-deflection row, an equivalent system in
        # which total reaction = total load holds to rounding instead of being lost
        # in the large beam entries of a stiff (small kappa) beam.
        translation = np.zeros(ndof)
        translation[0::2] = 1.0
        eq1 = (translation @ k_region1)[free]
        eq2 = (translation @ k_region2)[free]
        u = np.zeros((lam.size, ndof))
        # lam in slices: the stacked systems hold ndof^2 floats per lam, so a long
        # lam vector must not be solved in one piece (1e5 lam at n = 16 is 3 GB)
        step = max(1, SOLVE_FLOATS // (ndof * ndof))
        for start in range(0, lam.size, step):
            k2s = k2[start:start + step]
            kk = (k_beam + k_region1)[sub][None] + k2s[:, None, None] * k_region2[sub][None]
            rhs = np.repeat(load[free][None], k2s.size, axis=0)
            kk[:, 0, :] = eq1[None] + k2s[:, None] * eq2[None]
            rhs[:, 0] = translation @ load
            u_free = np.linalg.solve(kk, rhs[..., None])
            # One step of iterative refinement drives the equilibrium defect to rounding.
            u_free += np.linalg.solve(kk, rhs[..., None] - kk @ u_free)
            u[start:start + step, free] = u_free[..., 0]
        deflection = u[:, 0::2]
        slope = u[:, 1::2]
        integral = np.zeros((lam.size, 2))
        for e in range(2 * n):
            part = u[:, 2 * e : 2 * e + 4] @ fe
            integral[:, 0 if e < n else 1] += part
        rigid = integral[:, 0]
        compliant = k2 * integral[:, 1]

    total = rigid + compliant
    return SensorSolution(
        lam=lam,
        area_ratio=float(area_ratio),
        flexibility=float(flexibility),
        elements_per_region=n,
        force_ratio=rigid / total,
        rigid_reaction=rigid / total,
        compliant_reaction=compliant / total,
        x=x,
        deflection=deflection,
        slope=slope,
    )


class ToothTable:
    """Normalised tooth protrusion against force ratio, from the 2D sensor model.

    The rigid cylinder does not deform; the compliant annulus is compressed by
    the share of the load it carries divided by its own stiffness, so at a given
    load the protrusion of the rigid part is proportional to the compliant
    reaction. Normalised by its largest value (lam -> 0): 1 = softest tissue,
    0 = a stiff object that loads only the rigid part.
    """

    def __init__(self, area_ratio: float, flexibility: float) -> None:
        lam = np.concatenate(([0.0], np.logspace(-4, 4, 241)))
        sol = solve_sensor(lam, area_ratio, max(flexibility, 0.0))
        order = np.argsort(sol.force_ratio)
        self._ratio = sol.force_ratio[order]
        comp = sol.compliant_reaction[order]
        self._protrusion = comp / comp.max()

    def __call__(self, ratio: np.ndarray) -> np.ndarray:
        return np.clip(np.interp(ratio, self._ratio, self._protrusion), 0.0, 1.0)
