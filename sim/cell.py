"""One taxel of the array resolved: tissue on a rigid pillar inside a compliant annulus, by a Dini series.

The micro scale of the contact model (docs/simulator.md, "The taxel cell"). A
square array of pitch p is approximated, taxel by taxel, by the circle of equal
area (radius b = p/sqrt(pi)); the rigid pillar is the disc r < a with
a = b/sqrt(1 + A), the annulus a < r < b a Winkler support of stiffness per
area k_c = E_c/T_c. A tissue layer of thickness T and modulus E (Poisson's
ratio ``nu``) lies on the face and is squeezed by a rigid jaw; both contacts are
frictionless. At r = b the cell meets its neighbours: no shear and one radial
displacement all round (an array whose tissue may bulge out at the jaw's edge).

The face's downward displacement w(r) (0 on the pillar) is expanded in the
cell's own modes: its mean w_0 and the Dini modes J0(k_n r), J1(k_n b) = 0,
which are orthogonal over the disc and satisfy the conditions at r = b. The
layer's normal stiffness to each mode is exact for a frictionless layer:

    mean:  p_0 = (E/T) (d - w_0)                         (uniaxial stress)
    mode:  p_n = -S_n w_n,  S_n = E k_n (coth q + q/sinh^2 q) / (2 (1 - nu^2)),  q = k_n T

(S_n -> E k_n / (2 (1 - nu^2)), a half-space, once q is large: a pattern of the
pillars' scale decays within ~1/k_1 = 0.26 b of the face). Minimising the
energy of layer and annulus over w, a Galerkin basis on the annulus
w = sum c_j t P_j(2t - 1), r = a + (b - a) t^2, carries the square-root rise of
w at the pillar's edge. Then the total force is F = pi b^2 (E/T)(d - w_0), the
annulus carries 2 pi k_c int w r dr, and the pillar the rest.

Everything but E, T and k_c is a property of the area ratio alone (lengths in
units of b), so the mode tables are built once per A and each solve is a small
dense system. Converged to ~5e-4 in the force ratio at the default 1200 modes
and 24 basis functions (tested).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre
from scipy.special import j0, jn_zeros

from devices.errors import InvalidValueError

TISSUE_POISSON = 0.49  # soft tissue: near-incompressible (docs/simulator.md)
DINI_MODES = 1200
BASIS = 24
_PANEL_POINTS = 16


@dataclass(frozen=True)
class _Tables:
    """Mode tables of a unit cell (b = 1) of area ratio A."""

    a: float  # pillar radius / b
    k: np.ndarray  # (N,) mode wavenumbers k_n b
    gg: np.ndarray  # (M, M, N) g_in g_jn 2/J0(k_n)^2, g_jn = int phi_j J0(k_n rho) rho d rho: sum_n S_n gg is the layer's matrix
    m: np.ndarray  # (M,) int phi_j rho d rho
    mass: np.ndarray  # (M, M) int phi_i phi_j rho d rho


@functools.lru_cache(maxsize=8)
def _tables(area_ratio: float, modes: int = DINI_MODES, basis: int = BASIS) -> _Tables:
    a = 1.0 / math.sqrt(1.0 + area_ratio)
    k = jn_zeros(1, modes)
    # composite Gauss-Legendre on t in [0, 1]: enough panels to resolve the highest mode
    panels = max(8, int(modes * (1.0 - a) / 4) + 8)
    x, w = legendre.leggauss(_PANEL_POINTS)
    edges = np.linspace(0.0, 1.0, panels + 1)
    half = 0.5 * np.diff(edges)
    t = ((edges[:-1] + edges[1:]) / 2)[:, None] + half[:, None] * x[None, :]
    wt = (half[:, None] * w[None, :]).ravel()
    t = t.ravel()
    rho = a + (1.0 - a) * t * t
    weight = wt * 2.0 * (1.0 - a) * t * rho  # rho d rho
    phi = t[None, :] * legendre.legvander(2.0 * t - 1.0, basis - 1).T  # (M, Q)
    pw = phi * weight
    m = pw.sum(axis=1)
    mass = pw @ phi.T
    j0k = j0(k)
    g = np.empty((basis, modes))
    for lo in range(0, modes, 256):  # (modes x points) J0 table in slices: bounded memory
        g[:, lo:lo + 256] = pw @ j0(np.outer(k[lo:lo + 256], rho)).T
    gg = np.einsum("in,jn->ijn", g, g) * (2.0 / j0k**2)
    return _Tables(a, k, gg, m, mass)


@dataclass(frozen=True)
class CellSolution:
    """One taxel under uniform tissue, per mm of jaw squeeze (arrays broadcast over the moduli asked)."""

    force_ratio: np.ndarray  # pillar force over taxel force
    column_kpa_per_mm: np.ndarray  # taxel force per area per mm of squeeze: tissue and face in series
    face_kpa_per_mm: np.ndarray  # the face's own stiffness per area, mean pressure over mean sinking


def layer_mode_stiffness(modulus_kpa, thickness_mm, wavenumber_per_mm, nu: float = TISSUE_POISSON):
    """S(k): normal stiffness per area (kPa/mm) of a frictionless layer on a frictionless rigid base to a
    face displacement pattern of wavenumber k (Johnson, Contact Mechanics, layer kernels)."""
    q = np.asarray(wavenumber_per_mm, dtype=float) * thickness_mm
    big = q > 20.0
    qs = np.where(big, 1.0, q)
    shape = np.where(big, 1.0, 1.0 / np.tanh(qs) + qs / np.sinh(qs) ** 2)
    return np.asarray(modulus_kpa, dtype=float)[..., None] * (
        np.asarray(wavenumber_per_mm, dtype=float) * shape / (2.0 * (1.0 - nu * nu)))


def solve_cell(modulus_kpa, thickness_mm: float, pitch_mm: float, area_ratio: float,
               compliant_kpa_per_mm: float, nu: float = TISSUE_POISSON, *,
               modes: int = DINI_MODES, basis: int = BASIS) -> CellSolution:
    """The taxel cell for each modulus in ``modulus_kpa`` (kPa, > 0) under tissue ``thickness_mm`` thick."""
    e = np.atleast_1d(np.asarray(modulus_kpa, dtype=float))
    for name, v in (("thickness_mm", thickness_mm), ("pitch_mm", pitch_mm), ("area_ratio", area_ratio),
                    ("compliant_kpa_per_mm", compliant_kpa_per_mm)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidValueError(f"{name} must be positive and finite, got {v!r}")
    if not (np.isfinite(e).all() and (e > 0).all()):
        raise InvalidValueError("modulus_kpa must be positive and finite")
    if not 0.0 <= nu < 0.5:
        raise InvalidValueError(f"nu must be in [0, 0.5), got {nu!r}")
    tab = _tables(float(area_ratio), int(modes), int(basis))
    b = pitch_mm / math.sqrt(math.pi)
    # the layer's matrix is E times that of unit modulus: build it once per thickness
    s_unit = layer_mode_stiffness(1.0, thickness_mm, tab.k / b, nu)  # (N,) kPa/mm at E = 1
    layer = tab.gg @ s_unit  # (M, M); every term carries b^2 (int over b^2 rho d rho), divided out
    s0 = e / thickness_mm  # uniaxial stiffness of the mean mode
    kc = float(compliant_kpa_per_mm)
    mats = (e[:, None, None] * layer[None] + kc * tab.mass[None]
            + (2.0 * s0)[:, None, None] * np.outer(tab.m, tab.m)[None])
    c = np.linalg.solve(mats, (s0[:, None] * tab.m[None, :])[..., None])[..., 0]  # d = 1 mm
    w0 = 2.0 * (c @ tab.m)  # mean face sinking (mm)
    total = s0 * (1.0 - w0)  # mean pressure (kPa) over the cell
    annulus = 2.0 * kc * (c @ tab.m)  # annulus force over pi b^2 (kPa)
    shape = np.shape(modulus_kpa)
    with np.errstate(divide="ignore"):
        face = np.where(w0 > 0, total / w0, np.inf)
    return CellSolution((1.0 - annulus / total).reshape(shape), total.reshape(shape), face.reshape(shape))


@dataclass(frozen=True)
class CellTable:
    """``solve_cell`` tabulated in ln E for one face and thickness: what the contact model looks up."""

    ln_modulus: np.ndarray
    force_ratio: np.ndarray
    face_kpa_per_mm: np.ndarray

    def lookup(self, modulus_kpa) -> tuple[np.ndarray, np.ndarray]:
        """(force ratio, face stiffness) at moduli (kPa > 0), interpolated in ln E (clamped at the ends)."""
        x = np.log(np.asarray(modulus_kpa, dtype=float))
        return (np.interp(x, self.ln_modulus, self.force_ratio),
                np.exp(np.interp(x, self.ln_modulus, np.log(self.face_kpa_per_mm))))


TABLE_MODULI_KPA = (0.05, 2e5)
TABLE_POINTS = 161  # 20 a decade: linear interpolation in ln E good to ~1e-4 in the ratio (tested)


@functools.lru_cache(maxsize=64)
def cell_table(thickness_mm: float, pitch_mm: float, area_ratio: float, compliant_kpa_per_mm: float,
               nu: float = TISSUE_POISSON) -> CellTable:
    """The cell's force ratio and face stiffness over 0.05 kPa - 200 MPa for one face and thickness."""
    ln_e = np.linspace(*np.log(TABLE_MODULI_KPA), TABLE_POINTS)
    sol = solve_cell(np.exp(ln_e), thickness_mm, pitch_mm, area_ratio, compliant_kpa_per_mm, nu)
    return CellTable(ln_e, sol.force_ratio, sol.face_kpa_per_mm)
