"""The tissue across the jaw: a 3D linear-elastic layer squeezed onto the sensor face, by finite elements.

The macro scale of the contact model (docs/simulator.md, "Across the jaw"). The
tissue between the jaws is a layer of thickness T whose modulus may vary in
all three directions (inclusions below the surface), near-incompressible
(Poisson's ratio 0.49). Trilinear hexahedra on a tensor grid: one element per
taxel (or per few taxels on large arrays) under the jaw, a graded margin of
free tissue around it where the tissue goes on, layers through the thickness
with planes at every inclusion's top and bottom. Selective reduced integration
(deviatoric part at 2 x 2 x 2 points, volumetric at 1) keeps the near-
incompressible layer from locking.

Boundary conditions, all frictionless (wet tissue on polished jaws):

- the jaw (z = T, over the footprint): a prescribed downward displacement
  pattern (1 mm everywhere: parallel jaws);
- the sensor face (z = 0, over the footprint): a Winkler support per taxel, the
  face's own stiffness per area from the taxel cell (``sim.cell``), which
  depends on the tissue the pillars press;
- elsewhere (beyond the jaw, and the tissue's own edges) free.

A vanishing lateral spring (1e-6 of the face's) under the face removes the
rigid sliding and spinning that frictionless contacts leave free. Solved by
SuperLU; a variant of the same mesh (a vessel's pulse, stiffened tissue) by
conjugate gradients preconditioned with the first factorisation. The unknowns
are put in a nested-dissection order of the node columns before factorising.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from sim.cell import TISSUE_POISSON

_CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
_GAUSS = np.array([-1.0, 1.0]) / math.sqrt(3.0)
LATERAL_SPRING = 1e-6  # of the face's normal stiffness: removes rigid lateral motion, moves nothing else
MAX_ELEMENTS_ALONG = 24  # under the jaw; larger arrays put several taxels in one element
CG_TOLERANCE = 1e-10


def _strain_matrices(half: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """B ``(n, 6, 24)`` of axis-aligned boxes of half sizes ``half (n, 3)`` at natural point ``xi``."""
    f = 1.0 + _CORNERS * xi
    d = np.empty((half.shape[0], 8, 3))
    d[:, :, 0] = (_CORNERS[:, 0] * f[:, 1] * f[:, 2])[None] / (8.0 * half[:, 0:1])
    d[:, :, 1] = (_CORNERS[:, 1] * f[:, 0] * f[:, 2])[None] / (8.0 * half[:, 1:2])
    d[:, :, 2] = (_CORNERS[:, 2] * f[:, 0] * f[:, 1])[None] / (8.0 * half[:, 2:3])
    b = np.zeros((half.shape[0], 6, 24))
    for comp in range(3):
        b[:, comp, comp::3] = d[:, :, comp]
    b[:, 3, 0::3], b[:, 3, 1::3] = d[:, :, 1], d[:, :, 0]
    b[:, 4, 1::3], b[:, 4, 2::3] = d[:, :, 2], d[:, :, 1]
    b[:, 5, 0::3], b[:, 5, 2::3] = d[:, :, 2], d[:, :, 0]
    return b


def element_stiffness(half: np.ndarray, nu: float = TISSUE_POISSON) -> np.ndarray:
    """``(n, 24, 24)`` stiffness at unit Young's modulus, selectively reduced integration."""
    lam = nu / ((1 + nu) * (1 - 2 * nu))
    mu = 1.0 / (2 * (1 + nu))
    m = np.array([1.0, 1, 1, 0, 0, 0])
    dev = mu * (np.diag([2.0, 2, 2, 1, 1, 1]) - (2.0 / 3.0) * np.outer(m, m))
    vol = (lam + 2.0 * mu / 3.0) * np.outer(m, m)
    det = half.prod(axis=1)[:, None, None]
    k = np.zeros((half.shape[0], 24, 24))
    for a in _GAUSS:
        for b in _GAUSS:
            for c in _GAUSS:
                bm = _strain_matrices(half, np.array([a, b, c]))
                k += np.einsum("nji,jk,nkl->nil", bm, dev, bm) * det
    b0 = _strain_matrices(half, np.zeros(3))
    return k + np.einsum("nji,jk,nkl->nil", b0, vol, b0) * (8.0 * det)


def graded_edges(start: float, length: float, first: float, cells: int) -> np.ndarray:
    """``cells + 1`` edges from ``start`` over ``length``, the first cell ``first`` wide, growing geometrically."""
    if cells <= 0 or length <= 0:
        return np.array([start])
    if first * cells >= length:
        return start + np.linspace(0.0, length, cells + 1)
    lo, hi = 1.0 + 1e-12, 2.0
    while first * (hi**cells - 1) / (hi - 1) < length:
        hi *= 2.0
    for _ in range(100):  # bisection on the growth factor
        q = 0.5 * (lo + hi)
        if first * (q**cells - 1) / (q - 1) < length:
            lo = q
        else:
            hi = q
    return start + np.concatenate([[0.0], np.cumsum(first * q ** np.arange(cells))])


@dataclass(frozen=True)
class LayerMesh:
    """Node planes of the layer: x along the jaw, y across it, z up from the face (mm), and the footprint."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    footprint: tuple[float, float, float, float]  # x0, x1, y0, y1 of the jaw (and the face)

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.x) - 1, len(self.y) - 1, len(self.z) - 1

    def element_centres(self):
        c = [0.5 * (v[1:] + v[:-1]) for v in (self.x, self.y, self.z)]
        return np.meshgrid(*c, indexing="ij")

    def under_jaw(self) -> np.ndarray:
        """``(ex, ey)`` bottom cells inside the footprint."""
        x0, x1, y0, y1 = self.footprint
        xc = 0.5 * (self.x[1:] + self.x[:-1])
        yc = 0.5 * (self.y[1:] + self.y[:-1])
        return ((xc > x0) & (xc < x1))[:, None] & ((yc > y0) & (yc < y1))[None, :]


def _axis(centre: float, count: int, pitch: float, per: int, margin: float, margin_cells: int,
          lo: float, hi: float) -> np.ndarray:
    """Node positions along one axis: ``per`` taxels an element under the jaw, a graded margin, clipped."""
    half = 0.5 * count * pitch
    n = math.ceil(count / per)
    inner = np.linspace(centre - half, centre + half, n + 1)
    h = inner[1] - inner[0]
    right = graded_edges(centre + half, margin, h, margin_cells)
    left = 2 * (centre - half) - graded_edges(centre - half, margin, h, margin_cells)[::-1]
    nodes = np.concatenate([left[:-1], inner, right[1:]])
    # the tissue's own edges become node planes, and nothing lies beyond them
    inside = nodes[(nodes > lo) & (nodes < hi)]
    edges = [v for v in (lo, hi) if nodes[0] < v < nodes[-1]]
    nodes = np.unique(np.concatenate([inside, edges, [min(max(nodes[0], lo), hi)], [max(min(nodes[-1], hi), lo)]]))
    return nodes


def layer_mesh(rows: int, cols: int, pitch_mm: float, centre_mm: tuple[float, float], thickness_mm: float,
               tissue_mm: tuple[float, float], interfaces_mm=()) -> LayerMesh:
    """The mesh for a jaw of rows x cols taxels centred at ``centre_mm`` on tissue ``tissue_mm`` wide."""
    per = max(1, math.ceil(max(rows, cols) / MAX_ELEMENTS_ALONG))
    t = float(thickness_mm)
    margin = max(2.0 * t, 2.0 * pitch_mm * per)
    x = _axis(centre_mm[0], rows, pitch_mm, per, margin, 4, 0.0, tissue_mm[0])
    y = _axis(centre_mm[1], cols, pitch_mm, per, margin, 4, 0.0, tissue_mm[1])
    layers = int(np.clip(round(t / (0.75 * pitch_mm * per)), 4, 8))
    # finer at the face, where the films are; inclusion tops and bottoms are planes of their own
    z = graded_edges(0.0, t, min(t / layers, 0.5 * t / layers + 0.25 * pitch_mm * per), layers)
    gap = 0.4 * t / layers  # closer than this to an inclusion's plane, a graded plane gives way
    cuts = np.unique([v for v in interfaces_mm if gap < v < t - gap])
    base = z[1:-1]
    if cuts.size:
        base = base[np.abs(base[:, None] - cuts[None, :]).min(axis=1) > gap]
    z = np.concatenate([[0.0], np.sort(np.concatenate([base, cuts])), [t]])
    half = 0.5 * pitch_mm
    footprint = (centre_mm[0] - rows * half, centre_mm[0] + rows * half,
                 centre_mm[1] - cols * half, centre_mm[1] + cols * half)
    return LayerMesh(x, y, z, footprint)


def nested_dissection(nx: int, ny: int, leaf: int = 16) -> np.ndarray:
    """An order of the (nx, ny) grid of node columns: halves first, the line that separates them last.

    With each column's nodes kept together this is a nested-dissection order of the layer's
    matrix, so the factor fills in little (about 2-3 times faster than SuperLU's own orderings on
    a jaw's layer)."""
    order: list[np.ndarray] = []
    grid = np.arange(nx * ny).reshape(nx, ny)

    def split(block: np.ndarray) -> None:
        a, b = block.shape
        if a * b <= leaf or min(a, b) < 3:
            order.append(block.ravel())
        elif a >= b:
            m = a // 2
            split(block[:m])
            split(block[m + 1:])
            order.append(block[m])
        else:
            m = b // 2
            split(block[:, :m])
            split(block[:, m + 1:])
            order.append(block[:, m])

    split(grid)
    return np.concatenate(order)


class LayerModel:
    """The assembled layer for one mesh and modulus field; ``solve`` gives the face pressure per mm of squeeze."""

    def __init__(self, mesh: LayerMesh, element_modulus_kpa: np.ndarray, face_kpa_per_mm: np.ndarray,
                 nu: float = TISSUE_POISSON) -> None:
        self.mesh = mesh
        nx, ny, nz = (len(v) for v in (mesh.x, mesh.y, mesh.z))
        self._nodes = np.arange(nx * ny * nz).reshape(nx, ny, nz)
        ex, ey, ez = mesh.shape
        i, j, k = (a.ravel() for a in np.meshgrid(np.arange(ex), np.arange(ey), np.arange(ez), indexing="ij"))
        self._solid = np.asarray(element_modulus_kpa, dtype=float).ravel() > 0
        i, j, k = i[self._solid], j[self._solid], k[self._solid]
        half = 0.5 * np.stack([np.diff(mesh.x)[i], np.diff(mesh.y)[j], np.diff(mesh.z)[k]], axis=1)
        sizes, which = np.unique(np.round(half, 12), axis=0, return_inverse=True)
        self._unit_k = element_stiffness(sizes, nu)
        self._which = which.ravel()
        corners = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
        conn = np.stack([self._nodes[i + a, j + b, k + c] for a, b, c in corners], axis=1)
        dofs = (3 * conn[:, :, None] + np.arange(3)).reshape(-1, 24)
        self._rows = np.repeat(dofs, 24, axis=1).ravel()
        self._cols = np.tile(dofs, (1, 24)).ravel()
        self._ndof = 3 * nx * ny * nz
        used = np.zeros(self._ndof, bool)
        used[dofs.ravel()] = True
        # the jaw: top nodes over the footprint that belong to tissue
        x0, x1, y0, y1 = mesh.footprint
        eps = 1e-9 * max(1.0, abs(x1 - x0))
        top = self._nodes[:, :, -1][((mesh.x >= x0 - eps) & (mesh.x <= x1 + eps))[:, None]
                                    & ((mesh.y >= y0 - eps) & (mesh.y <= y1 + eps))[None, :]]
        top = top[used[3 * top + 2]]
        self._jaw_nodes = top
        fixed = np.zeros(self._ndof, bool)
        fixed[3 * top + 2] = True
        self._free = np.flatnonzero(used & ~fixed)
        self._fixed = np.flatnonzero(fixed)
        self._face = np.asarray(face_kpa_per_mm, dtype=float)  # (ex, ey) bottom cells, 0 where none
        self._moduli = np.asarray(element_modulus_kpa, dtype=float).ravel()[self._solid]
        self._matrix = self._assemble(self._moduli, self._face)
        # the free dofs in nested-dissection order of their columns (z fastest within a column)
        columns = nested_dissection(nx, ny)
        order = (3 * (columns[:, None] * nz + np.arange(nz)).ravel()[:, None] + np.arange(3)).ravel()
        position = np.full(self._ndof, -1)
        position[self._free] = np.arange(self._free.size)
        self._order = position[order][position[order] >= 0]
        kff = self._matrix[self._free][:, self._free]
        self._lu = self._factor(kff)
        self._coupling = self._matrix[self._free][:, self._fixed]

    def _factor(self, kff: sp.spmatrix):
        """SuperLU of the SPD matrix in the nested-dissection order (no pivoting needed)."""
        p = self._order
        lu = spla.splu(kff[p][:, p].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
        inverse = np.empty_like(p)
        inverse[p] = np.arange(p.size)

        def solve(b: np.ndarray) -> np.ndarray:
            return lu.solve(np.ascontiguousarray(b[p]))[inverse]

        return solve

    def _assemble(self, moduli: np.ndarray, face: np.ndarray) -> sp.csr_matrix:
        values = (self._unit_k[self._which] * moduli[:, None, None]).ravel()
        k = sp.csr_matrix((values, (self._rows, self._cols)), shape=(self._ndof, self._ndof))
        return k + sp.diags(self._face_springs(face))

    def _face_springs(self, face: np.ndarray) -> np.ndarray:
        mesh = self.mesh
        spring = np.zeros(self._ndof)
        ci, cj = np.nonzero(face > 0)
        quarter = face[ci, cj] * np.diff(mesh.x)[ci] * np.diff(mesh.y)[cj] / 4.0
        for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
            n = self._nodes[ci + a, cj + b, 0]
            np.add.at(spring, 3 * n + 2, quarter)
            np.add.at(spring, 3 * n, LATERAL_SPRING * quarter)
            np.add.at(spring, 3 * n + 1, LATERAL_SPRING * quarter)
        return spring

    def jaw_node_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) mm of each jaw node, in the order of ``jaw_pattern``."""
        ix, iy, _ = np.unravel_index(self._jaw_nodes, self._nodes.shape)
        return self.mesh.x[ix], self.mesh.y[iy]

    def jaw_pattern(self, along_mm_per_mm: float = 0.0) -> np.ndarray:
        """Downward jaw displacement at each jaw node: 1 mm at the footprint's centre, tilted along x (a
        hinged jaw; never below 0: the jaw's heel beyond the hinge does not pull)."""
        x0, x1, _, _ = self.mesh.footprint
        xs = self.jaw_node_xy()[0]
        return np.maximum(1.0 + along_mm_per_mm * (xs - 0.5 * (x0 + x1)), 0.0)

    def solve(self, jaw_down_mm: np.ndarray, element_modulus_kpa: np.ndarray | None = None,
              face_kpa_per_mm: np.ndarray | None = None) -> np.ndarray:
        """``(nx, ny)`` the face's downward displacement (mm) at each node for the jaw moved down by ``jaw_down_mm``.

        With another modulus field or face (same mesh), solved by conjugate
        gradients preconditioned with the factorisation of the first.
        """
        u = np.zeros(self._ndof)
        u[3 * self._jaw_nodes + 2] = -np.asarray(jaw_down_mm, dtype=float)
        face = self._face if face_kpa_per_mm is None else np.asarray(face_kpa_per_mm, dtype=float)
        if element_modulus_kpa is None and face_kpa_per_mm is None:
            rhs = -(self._coupling @ u[self._fixed])
            u[self._free] = self._lu(rhs)
        else:
            moduli = (self._moduli if element_modulus_kpa is None
                      else np.asarray(element_modulus_kpa, dtype=float).ravel()[self._solid])
            k = self._assemble(moduli, face)
            kff = k[self._free][:, self._free]
            rhs = -(k[self._free][:, self._fixed] @ u[self._fixed])
            pre = spla.LinearOperator(kff.shape, matvec=self._lu, dtype=float)
            x0 = self._lu(rhs)
            sol, info = spla.cg(kff, rhs, x0=x0, rtol=CG_TOLERANCE, maxiter=500, M=pre)
            if info != 0:  # not converged: a direct solve of this variant
                sol = self._factor(kff)(rhs)
            u[self._free] = sol
        return -u[2::3].reshape(self._nodes.shape)[:, :, 0]
