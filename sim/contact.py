"""Tissue on the sensor face: an elastic layer squeezed between the jaw and the taxels.

The independent forward model of the simulator (docs/simulator.md, "The contact
model", derives it). It never imports the calibration (an import-linter contract
in pyproject.toml): what it predicts is physics, which the calibration must then
measure, not a copy of the curve the pipeline inverts.

The tissue is a layer of thickness T (the jaw gap) and Young's modulus E(x, y),
nearly incompressible (shear modulus G = E/3). Its vertical displacement u(x, y, z)
is the one unknown field (horizontal displacements neglected: the Vlasov
assumption, without fixing the profile through the thickness), so the strain
energy is

    U = 1/2 integral of [ E (du/dz)^2 + G |grad_xy u|^2 ] dV :

columns of tissue compress like the paper's Winkler springs (E/T per area in
uniaxial stress) and are coupled by shear, which spreads a load laterally over
about T. The jaw (z = T) is rigid and moves down by d; the face (z = 0) is each
taxel's rigid pillar (area A_r = pitch^2/(1 + A), a square at the taxel centre)
in its compliant annulus (the rest of the taxel, a Winkler layer of modulus E_c
and thickness T_c). The pillar's film measures the pillar's reaction, the total
film the taxel's.

Discretisation: cell-centred finite volumes on a tensor grid aligned with every
pillar's edges (so the areas are exact at any refinement), ``layers`` cells
through the thickness; an SPD sparse system solved by SuperLU. With no shear
(``coupling=0``) each column is independent and a uniform layer gives the closed
form FR = (1 + lam)/(1 + lam + A), lam = E T_c/(E_c T) (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from devices.errors import InvalidValueError

SHEAR_PER_YOUNG = 1.0 / 3.0  # G/E of an incompressible solid (nu = 1/2)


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
    def pillar_side_mm(self) -> float:
        """Side of the square rigid pillar of area A_r = pitch^2/(1 + A)."""
        return self.pitch_mm / math.sqrt(1.0 + self.area_ratio)

    @property
    def compliant_stiffness_kpa_per_mm(self) -> float:
        """E_c/T_c: the annulus's Winkler stiffness per area."""
        return self.compliant_modulus_kpa / self.compliant_thickness_mm


@dataclass(frozen=True)
class Mesh:
    """Refinement: cells across a pillar, across each annulus strip, and through the thickness."""

    pillar_cells: int = 2
    annulus_cells: int = 2
    layers: int = 6

    def __post_init__(self) -> None:
        for name in ("pillar_cells", "annulus_cells", "layers"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 64):
                raise InvalidValueError(f"mesh {name} must be an integer in 1..64, got {v!r}")

    def refined(self, factor: int = 2) -> Mesh:
        return Mesh(self.pillar_cells * factor, self.annulus_cells * factor, self.layers * factor)


def _axis_edges(n_taxels: int, pitch: float, side: float, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges along one axis (taxel 0 centred at 0) and whether each cell lies on a pillar."""
    half_gap = 0.5 * (pitch - side)
    one = np.concatenate([
        np.linspace(-0.5 * pitch, -0.5 * side, mesh.annulus_cells + 1)[:-1],
        np.linspace(-0.5 * side, 0.5 * side, mesh.pillar_cells + 1)[:-1],
        np.linspace(0.5 * side, 0.5 * pitch, mesh.annulus_cells + 1)[:-1],
    ])
    on_pillar = np.zeros(one.size, bool)
    on_pillar[mesh.annulus_cells:mesh.annulus_cells + mesh.pillar_cells] = True
    assert half_gap > 0
    edges = (one[None, :] + pitch * np.arange(n_taxels)[:, None]).ravel()
    edges = np.append(edges, (n_taxels - 0.5) * pitch)
    return edges, np.tile(on_pillar, n_taxels)


@dataclass(frozen=True)
class FaceGrid:
    """The in-plane cells of a face: centres (relative to taxel (0, 0)), sizes, pillar mask, owner taxel."""

    x_mm: np.ndarray  # (nx,) cell centres along rows
    y_mm: np.ndarray  # (ny,) along cols
    dx_mm: np.ndarray
    dy_mm: np.ndarray
    pillar: np.ndarray  # (nx, ny) bool
    taxel_row: np.ndarray  # (nx,) int
    taxel_col: np.ndarray  # (ny,) int


def face_grid(face: FaceGeometry, mesh: Mesh) -> FaceGrid:
    ex, px = _axis_edges(face.rows, face.pitch_mm, face.pillar_side_mm, mesh)
    ey, py = _axis_edges(face.cols, face.pitch_mm, face.pillar_side_mm, mesh)
    per = 2 * mesh.annulus_cells + mesh.pillar_cells
    return FaceGrid(
        x_mm=0.5 * (ex[1:] + ex[:-1]), y_mm=0.5 * (ey[1:] + ey[:-1]),
        dx_mm=np.diff(ex), dy_mm=np.diff(ey),
        pillar=px[:, None] & py[None, :],
        taxel_row=np.repeat(np.arange(face.rows), per), taxel_col=np.repeat(np.arange(face.cols), per),
    )


@dataclass(frozen=True)
class ContactSolution:
    """Per-taxel reactions (N) for a jaw displacement of 1 mm: pillar, whole taxel, and the jaw's total."""

    rigid_n_per_mm: np.ndarray  # (rows, cols)
    total_n_per_mm: np.ndarray  # (rows, cols)
    jaw_n_per_mm: float

    @property
    def force_ratio(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.total_n_per_mm > 0, self.rigid_n_per_mm / self.total_n_per_mm, np.nan)

    def unit_loads(self) -> np.ndarray:
        """``(rows, cols, 2)`` newtons through (rigid, total) film per newton of jaw force."""
        out = np.zeros((*self.total_n_per_mm.shape, 2))
        if self.jaw_n_per_mm > 0:
            out[..., 0] = self.rigid_n_per_mm / self.jaw_n_per_mm
            out[..., 1] = self.total_n_per_mm / self.jaw_n_per_mm
        return out


def _harmonic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((a > 0) & (b > 0), 2.0 * a * b / (a + b), 0.0)


def layer_thicknesses_mm(thickness_mm: float, face: FaceGeometry, mesh: Mesh) -> np.ndarray:
    """Cell heights through the layer, face first: graded geometrically from the pillar's cell size.

    The field varies fastest next to the pillar's edges, on the scale of the pillar
    cells; far from the face only on the scale of the pitch and of T. The first
    layer is as high as a pillar cell is wide (or T/layers if that is smaller) and
    the heights grow by a constant factor to fill T.
    """
    n = mesh.layers
    first = min(thickness_mm / n, face.pillar_side_mm / mesh.pillar_cells)
    if n == 1 or first * n >= thickness_mm * (1 - 1e-12):
        return np.full(n, thickness_mm / n)
    from scipy.optimize import brentq

    def excess(q):
        return first * (q**n - 1) / (q - 1) - thickness_mm

    q = brentq(excess, 1.0 + 1e-9, 1e3)
    return first * q ** np.arange(n)


def solve_contact(modulus_kpa: np.ndarray, thickness_mm: float, face: FaceGeometry,
                  mesh: Mesh = Mesh(), coupling: float = 1.0) -> ContactSolution:
    """Reactions of the face when the jaw moves 1 mm into a layer of modulus ``modulus_kpa``.

    ``modulus_kpa`` is ``(nx, ny)`` on ``face_grid(face, mesh)``'s cells (0 or NaN:
    no tissue there). ``coupling`` scales the shear modulus G = coupling * E/3 (0:
    independent columns, the paper's Winkler model). Units: kPa and mm, so forces
    come out in mN per mm and are converted to N per mm.
    """
    t = float(thickness_mm)
    if not (math.isfinite(t) and t > 0):
        raise InvalidValueError(f"thickness_mm must be positive and finite, got {thickness_mm!r}")
    grid = face_grid(face, mesh)
    e = np.nan_to_num(np.asarray(modulus_kpa, dtype=float), nan=0.0)
    if e.shape != grid.pillar.shape:
        raise InvalidValueError(f"modulus grid is {e.shape}, the mesh has {grid.pillar.shape} cells")
    if np.any(e < 0):
        raise InvalidValueError("modulus_kpa must be >= 0")
    nx, ny, nz = e.shape[0], e.shape[1], mesh.layers
    dz = layer_thicknesses_mm(t, face, mesh)
    area = grid.dx_mm[:, None] * grid.dy_mm[None, :]
    on = e > 0
    index = -np.ones((nx, ny), np.int64)
    index[on] = np.arange(int(on.sum()))
    n_col = int(on.sum())
    rows_ = face.rows
    if n_col == 0:
        zeros = np.zeros((rows_, face.cols))
        return ContactSolution(zeros, zeros.copy(), 0.0)
    e_on, a_on = e[on], area[on]
    ea = e_on * a_on
    vertical = ea[None, :] / (0.5 * (dz[1:] + dz[:-1]))[:, None]  # (nz - 1, n): centre to centre
    kc = face.compliant_stiffness_kpa_per_mm
    half = 2.0 * ea / dz[0]  # bottom cell centre to the face
    bottom = np.where(grid.pillar[on], half, 1.0 / (1.0 / half + 1.0 / (kc * a_on)))
    top = 2.0 * ea / dz[-1]
    g = coupling * SHEAR_PER_YOUNG * e
    # Lateral conductances between neighbouring cells of one layer (harmonic mean of G).
    cx = _harmonic(g[1:, :], g[:-1, :]) * grid.dy_mm[None, :] / (0.5 * (grid.dx_mm[1:] + grid.dx_mm[:-1]))[:, None]
    cy = _harmonic(g[:, 1:], g[:, :-1]) * grid.dx_mm[:, None] / (0.5 * (grid.dy_mm[1:] + grid.dy_mm[:-1]))[None, :]
    ii, jj, vv = [], [], []
    diag = np.zeros((nz, n_col))
    diag[0] += bottom
    diag[-1] += top
    for k in range(nz - 1):
        diag[k] += vertical[k]
        diag[k + 1] += vertical[k]
        a_idx = k * n_col + np.arange(n_col)
        ii += [a_idx, a_idx + n_col]
        jj += [a_idx + n_col, a_idx]
        vv += [-vertical[k], -vertical[k]]
    for c, sl_a, sl_b in ((cx, (slice(1, None), slice(None)), (slice(None, -1), slice(None))),
                          (cy, (slice(None), slice(1, None)), (slice(None), slice(None, -1)))):
        mask = c > 0
        ia, ib, c_unit = index[sl_a][mask], index[sl_b][mask], c[mask]
        for k in range(nz):
            off = k * n_col
            cv = c_unit * dz[k]
            ii += [ia + off, ib + off]
            jj += [ib + off, ia + off]
            vv += [-cv, -cv]
            np.add.at(diag[k], ia, cv)
            np.add.at(diag[k], ib, cv)
    n = nz * n_col
    ii.append(np.arange(n))
    jj.append(np.arange(n))
    vv.append(diag.ravel())
    k_mat = sp.csc_matrix((np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))), shape=(n, n))
    rhs = np.zeros(n)
    rhs[(nz - 1) * n_col:] = top  # the jaw at displacement 1
    u = spla.spsolve(k_mat, rhs, permc_spec="MMD_AT_PLUS_A")
    u0, u_top = u[:n_col], u[(nz - 1) * n_col:]
    reaction = bottom * u0 * 1e-3  # mN -> N
    jaw = float(np.sum(top * (1.0 - u_top)) * 1e-3)
    pillar_on = grid.pillar[on]
    r_idx = np.broadcast_to(grid.taxel_row[:, None], (nx, ny))[on]
    c_idx = np.broadcast_to(grid.taxel_col[None, :], (nx, ny))[on]
    rigid = np.zeros((rows_, face.cols))
    total = np.zeros((rows_, face.cols))
    np.add.at(total, (r_idx, c_idx), reaction)
    np.add.at(rigid, (r_idx[pillar_on], c_idx[pillar_on]), reaction[pillar_on])
    return ContactSolution(rigid, total, jaw)


def closed_form_ratio(modulus_kpa, thickness_mm, face: FaceGeometry) -> np.ndarray:
    """The paper's rigid-indenter force ratio (1 + lam)/(1 + lam + A), lam = E T_c/(E_c T)."""
    lam = (np.asarray(modulus_kpa, dtype=float) * face.compliant_thickness_mm
           / (face.compliant_modulus_kpa * float(thickness_mm)))
    return (1.0 + lam) / (1.0 + lam + face.area_ratio)
