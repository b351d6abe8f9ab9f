"""Tissue on the sensor face: a shear-coupled elastic layer squeezed between the jaw and the taxels.

The simulator's independent forward model (derived in docs/simulator.md, "The
contact model"). It never imports the calibration (an import-linter contract in
pyproject.toml): what it predicts is physics for the calibration to measure, not
a copy of the curve the pipeline inverts.

Two scales:

1. **Across the jaw** (cells of ``pitch/cells_per_taxel`` on the face): the tissue
   is a Pasternak layer in Vlasov's form. A layer of thickness T and modulus
   E(x, y) is squeezed by the rigid jaw (displacement d) onto the face, which
   yields by w(x, y). With the vertical displacement linear through the layer,
   u = w + (d - w) z/T, the energy per area is

       1/2 (E/T)(d - w)^2 + 1/2 (G T/3) |grad w|^2 + 1/2 k_f w^2,

   G = E/3 (nearly incompressible). Minimising gives the sparse SPD system
   (E/T + k_f) w - div((G T/3) grad w) = (E/T) d, whose decay length
   sqrt(G T/3 / (E/T + k_f)) is about T/3: a point load spreads over about T.
   The face pressure is p = k_f w; the tissue's effective stiffness per area seen
   by the face is k_eff = p/(d - w) (E/T where nothing varies laterally).
2. **Within a taxel**: the paper's two regions, the tissue over the rigid pillar
   (area A_r = pitch^2/(1 + A)) and over the compliant annulus (A_c = A A_r,
   modulus E_c, thickness T_c) in series with it. With the taxel's mean k_eff in
   place of E/T, lam = k_eff T_c/E_c, the rigid share is (1 + lam)/(1 + lam + A),
   and the face stiffness k_f the layer sees is the one that makes the taxel's
   total stiffness the paper's: k_eff k_f/(k_eff + k_f) = [A_r k + A_c (k ⊕ E_c/T_c)]/(A_r + A_c).

With ``coupling = 0`` every cell is independent and a uniform layer gives the
closed form FR = (1 + lam)/(1 + lam + A), lam = E T_c/(E_c T), exactly; with
coupling a uniform layer still does (nothing varies laterally), while a stiff
inclusion's load leaks into its soft surroundings over about T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from devices.errors import InvalidValueError

SHEAR_PER_YOUNG = 1.0 / 3.0  # G/E of an incompressible solid (nu = 1/2)
VLASOV_PROFILE = 1.0 / 3.0  # integral of (1 - z/T)^2 dz / T: the linear profile's shear share


@dataclass(frozen=True)
class FaceGeometry:
    """The sensor face: rows x cols taxels at ``pitch_mm``, area ratio A, compliant layer E_c, T_c."""

    rows: int
    cols: int
    pitch_mm: float
    area_ratio: float
    compliant_modulus_kpa: float
    compliant_thickness_mm: float

    def __post_init__(self) -> None:
        for name in ("pitch_mm", "area_ratio", "compliant_modulus_kpa", "compliant_thickness_mm"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise InvalidValueError(f"{name} must be positive and finite, got {v!r}")
        if not (self.rows >= 1 and self.cols >= 1):
            raise InvalidValueError(f"the face needs at least one taxel, got {self.rows}x{self.cols}")

    @property
    def compliant_stiffness_kpa_per_mm(self) -> float:
        """E_c/T_c: the annulus's Winkler stiffness per area."""
        return self.compliant_modulus_kpa / self.compliant_thickness_mm

    def lam(self, stiffness_kpa_per_mm) -> np.ndarray:
        """The paper's lam for a tissue stiffness per area k (E/T for a column): k T_c/E_c."""
        return np.asarray(stiffness_kpa_per_mm, dtype=float) / self.compliant_stiffness_kpa_per_mm

    def rigid_share(self, stiffness_kpa_per_mm) -> np.ndarray:
        """The rigid pillar's share of a taxel's load, (1 + lam)/(1 + lam + A)."""
        lam = self.lam(stiffness_kpa_per_mm)
        return (1.0 + lam) / (1.0 + lam + self.area_ratio)

    def taxel_stiffness(self, k_tissue) -> np.ndarray:
        """Mean stiffness per area of a taxel under tissue of stiffness per area k (the paper's two regions)."""
        k = np.asarray(k_tissue, dtype=float)
        kc = self.compliant_stiffness_kpa_per_mm
        with np.errstate(invalid="ignore", divide="ignore"):
            annulus = np.where(k > 0, k * kc / (k + kc), 0.0)
        return (k + self.area_ratio * annulus) / (1.0 + self.area_ratio)


def closed_form_ratio(modulus_kpa, thickness_mm, face: FaceGeometry) -> np.ndarray:
    """The paper's rigid-indenter force ratio (1 + lam)/(1 + lam + A), lam = E T_c/(E_c T)."""
    return face.rigid_share(np.asarray(modulus_kpa, dtype=float) / float(thickness_mm))


@dataclass(frozen=True)
class ContactSolution:
    """Per-taxel reactions (N) for a jaw displacement of 1 mm, and the tissue stiffness each taxel saw."""

    rigid_n_per_mm: np.ndarray  # (rows, cols)
    total_n_per_mm: np.ndarray  # (rows, cols)
    stiffness_kpa_per_mm: np.ndarray  # (rows, cols) mean k_eff over the taxel's tissue cells (NaN: none)

    @property
    def jaw_n_per_mm(self) -> float:
        """The jaw's stiffness: its force per mm of squeeze."""
        return float(self.total_n_per_mm.sum())

    @property
    def force_ratio(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.total_n_per_mm > 0, self.rigid_n_per_mm / self.total_n_per_mm, np.nan)

    def unit_loads(self) -> np.ndarray:
        """``(rows, cols, 2)`` newtons through (rigid, total) film per newton of jaw force."""
        out = np.zeros((*self.total_n_per_mm.shape, 2))
        jaw = self.jaw_n_per_mm
        if jaw > 0:
            out[..., 0] = self.rigid_n_per_mm / jaw
            out[..., 1] = self.total_n_per_mm / jaw
        return out


def _harmonic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((a > 0) & (b > 0), 2.0 * a * b / (a + b), 0.0)


def solve_contact(modulus_kpa: np.ndarray, thickness_mm: float, face: FaceGeometry,
                  coupling: float = 1.0) -> ContactSolution:
    """Reactions of every taxel when the jaw squeezes a layer of modulus ``modulus_kpa`` by 1 mm.

    ``modulus_kpa`` is ``(rows*n, cols*n)``: n x n cells per taxel, row-major like
    the taxels (0 or NaN: no tissue on that cell). ``coupling`` scales the shear
    modulus (1: G = E/3; 0: independent columns, the paper's Winkler model).
    Units kPa and mm (forces in mN, returned in N).
    """
    t = float(thickness_mm)
    if not (math.isfinite(t) and t > 0):
        raise InvalidValueError(f"thickness_mm must be positive and finite, got {thickness_mm!r}")
    e = np.nan_to_num(np.asarray(modulus_kpa, dtype=float), nan=0.0)
    nx, ny = e.shape
    if nx % face.rows or ny % face.cols or nx // face.rows != ny // face.cols:
        raise InvalidValueError(f"modulus grid {e.shape} is not n x n cells on each of {face.rows}x{face.cols} taxels")
    if np.any(e < 0):
        raise InvalidValueError("modulus_kpa must be >= 0")
    n = nx // face.rows
    h = face.pitch_mm / n
    area = h * h
    k_t = e / t  # tissue column stiffness per area
    on = k_t > 0
    k_face = np.zeros_like(k_t)
    k_taxel = face.taxel_stiffness(k_t[on])
    k_face[on] = k_taxel * k_t[on] / (k_t[on] - k_taxel)  # series with k_t gives the taxel's stiffness
    shear = coupling * SHEAR_PER_YOUNG * VLASOV_PROFILE * e * t  # G T/3 per cell
    index = -np.ones((nx, ny), np.int64)
    count = int(on.sum())
    index[on] = np.arange(count)
    diag = ((k_t + k_face) * area)[on]
    ii, jj, vv = [], [], []
    for c, a_sl, b_sl in ((_harmonic(shear[1:], shear[:-1]), np.s_[1:, :], np.s_[:-1, :]),
                          (_harmonic(shear[:, 1:], shear[:, :-1]), np.s_[:, 1:], np.s_[:, :-1])):
        mask = c > 0  # edge length h over centre distance h: the conductance is the shear parameter
        ia, ib, cv = index[a_sl][mask], index[b_sl][mask], c[mask]
        ii += [ia, ib]
        jj += [ib, ia]
        vv += [-cv, -cv]
        np.add.at(diag, ia, cv)
        np.add.at(diag, ib, cv)
    w = np.zeros((nx, ny))
    if count:
        ii.append(np.arange(count))
        jj.append(np.arange(count))
        vv.append(diag)
        k_mat = sp.csc_matrix((np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))),
                              shape=(count, count))
        w[on] = spla.spsolve(k_mat, (k_t * area)[on])
    pressure = k_face * w  # kPa per mm of jaw squeeze
    with np.errstate(invalid="ignore", divide="ignore"):
        k_eff = np.where(on, pressure / (1.0 - w), 0.0)
    blocks = (face.rows, n, face.cols, n)
    total = (pressure * area).reshape(blocks).sum(axis=(1, 3)) * 1e-3  # mN -> N
    cells = on.reshape(blocks).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        k_mean = np.where(cells > 0, k_eff.reshape(blocks).sum(axis=(1, 3)) / cells, np.nan)
    rigid = np.where(cells > 0, total * face.rigid_share(np.nan_to_num(k_mean)), 0.0)
    return ContactSolution(rigid, total, k_mean)


def cell_centres_mm(rows: int, cols: int, pitch_mm: float, cells_per_taxel: int,
                    x_mm: float, y_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Tissue coordinates of the cell centres ``(rows*n,)`` and ``(cols*n,)`` for a jaw centred at (x, y)."""
    n = cells_per_taxel
    h = pitch_mm / n

    def axis(count: int, centre: float) -> np.ndarray:
        return centre + (np.arange(count * n) + 0.5) * h - 0.5 * count * pitch_mm

    return axis(rows, x_mm), axis(cols, y_mm)
