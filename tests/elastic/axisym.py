"""Axisymmetric linear elasticity by finite elements: the core of the independent reference.

Formulation
-----------
Small-strain isotropic elasticity in cylindrical coordinates (r, z), axisymmetric and
torsion-free: displacements (u_r, u_z), strains [e_rr, e_zz, e_tt = u_r / r, g_rz]. Units: mm
and kPa, so forces come out in mN (kPa * mm^2 = mN).

Elements are bilinear quadrilaterals on a structured, tensor-product mesh (every element an
axis-aligned rectangle, so the Jacobian is diagonal). Near-incompressible tissue (nu = 0.49 and
above) would lock with full 2 x 2 integration, so the stiffness is split into a deviatoric part
2 mu (e - tr e / 3)^2, integrated at 2 x 2 Gauss points, and a volumetric part K (tr e)^2 in
which tr e is replaced by the element's mean dilatation (its integral over the element's volume
2 pi r dA, divided by that volume): the B-bar method of Hughes (1980), one pressure per element.
The deviatoric part is fully integrated, so no spurious zero-energy modes appear.

Why not the simpler selective reduced integration (volumetric part at the centre only): in
axisymmetry the weight 2 pi r makes that one-point rule inexact for the nodal forces of a
uniform pressure, which leaves spurious vertical nodal forces of order K tr(e) h dh where the
mesh is graded. Displacements and total forces of a patch test stay exact (the spurious forces
cancel in sums), but its face pressures, reaction over nodal area, are wrong by up to 17 % on a
graded mesh, and the split of a face's force between pillar and annulus moves (by 3e-5 of the
force ratio between two outer conditions that must give it exactly equal, cell.py). The mean
dilatation integrates those forces exactly. Both older rules stay selectable, so the tests show
what they would catch. The modulus may differ from element to element (inclusions); Poisson's
ratio is one number.

Constraints are eliminated exactly (no penalty): a degree of freedom is free, prescribed, or
tied to others (several DOFs sharing one unknown, e.g. the uniform u_r of an array cell's
outer boundary). The reduced system is solved by a sparse direct LU (scipy's SuperLU).

What was checked (tests/elastic/test_reference.py): a uniaxial-stress patch test (forces,
displacements and every nodal face pressure) and confined compression on a graded mesh are
exact to rounding (the one-point rule fails the pressures);
the thick-walled cylinder under internal pressure (Lame, plane strain) converges to the closed
form at nu = 0.49, 0.499 and 0.4999 alike, while full integration of the same mesh locks (its
error grows as nu -> 1/2), so the test can tell locking from its absence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

GAUSS_2 = np.array([-1.0, 1.0]) / np.sqrt(3.0)
# Local node order of an element (i, j): (i, j), (i+1, j), (i+1, j+1), (i, j+1).
_XI = np.array([-1.0, 1.0, 1.0, -1.0])
_ETA = np.array([-1.0, -1.0, 1.0, 1.0])


def graded_axis(points: Sequence[tuple[float, float]], h_max: float, growth: float = 1.2,
                subdivide: int = 1) -> np.ndarray:
    """Node coordinates along one axis, fine at given points and growing geometrically away.

    ``points`` are (x, h) pairs, sorted, the first and last the ends of the axis: every x
    becomes a node and the element size near it is about h, growing by ``growth`` per element
    away from it up to ``h_max``. ``subdivide`` splits every element into that many equal
    parts, so meshes of a refinement study are nested and keep their grading.
    """
    xs = np.array([p[0] for p in points], dtype=float)
    hs = np.array([p[1] for p in points], dtype=float)
    if np.any(np.diff(xs) <= 0) or np.any(hs <= 0) or growth < 1.0:
        raise ValueError("graded_axis: points must increase, sizes be positive, growth >= 1")

    def size(x: float) -> float:
        return min(h_max, float(np.min(hs + (growth - 1.0) * np.abs(x - xs))))

    nodes = [xs[0]]
    for left, right in zip(xs[:-1], xs[1:], strict=True):
        seg = [left]
        while True:
            x = seg[-1]
            h = size(x)
            for _ in range(3):  # size at the element's middle
                h = size(min(x + 0.5 * h, right))
            if x + h >= right:
                # End on `right`: stretch the nodes so far if the gap left is small, else add
                # one more and compress; either way by a factor close to one.
                if len(seg) == 1 or right - x >= 0.5 * h:
                    seg.append(x + h)
                break
            seg.append(x + h)
        seg_arr = np.array(seg)
        seg_arr = left + (seg_arr - left) * (right - left) / (seg_arr[-1] - left)
        seg_arr[-1] = right
        nodes.extend(seg_arr[1:])
    base = np.array(nodes)
    if subdivide > 1:
        t = np.arange(subdivide) / subdivide
        base = np.concatenate([(base[:-1, None] + np.diff(base)[:, None] * t).ravel(), base[-1:]])
    return base


@dataclass(frozen=True)
class Mesh:
    """A structured mesh of rectangles: node (i, j) at (r[i], z[j]) has index i + (nr + 1) j."""

    r: np.ndarray
    z: np.ndarray

    @property
    def nr(self) -> int:
        return len(self.r) - 1

    @property
    def nz(self) -> int:
        return len(self.z) - 1

    @property
    def n_nodes(self) -> int:
        return len(self.r) * len(self.z)

    def node(self, i_r, i_z):
        """Node index (or indices, numpy-broadcast) of grid position (i_r, i_z)."""
        return np.asarray(i_r) + len(self.r) * np.asarray(i_z)

    def elements(self) -> np.ndarray:
        """(n_elements, 4) node indices, element e = i + nr j, local order as _XI, _ETA."""
        i, j = np.meshgrid(np.arange(self.nr), np.arange(self.nz), indexing="xy")
        i, j = i.ravel(), j.ravel()
        return np.stack([self.node(i, j), self.node(i + 1, j), self.node(i + 1, j + 1),
                         self.node(i, j + 1)], axis=1)

    def centroids(self) -> tuple[np.ndarray, np.ndarray]:
        """(r, z) of every element's centre, in element order."""
        rc, zc = np.meshgrid(0.5 * (self.r[1:] + self.r[:-1]), 0.5 * (self.z[1:] + self.z[:-1]),
                             indexing="xy")
        return rc.ravel(), zc.ravel()


def _b_matrices(r0, hr, hz, xi, eta):
    """Strain-displacement matrices (n_e, 4, 8) at local point (xi, eta), and the radius there."""
    n = 0.25 * (1 + _XI * xi) * (1 + _ETA * eta)
    dn_dr = 0.25 * _XI * (1 + _ETA * eta) * (2.0 / hr[:, None])
    dn_dz = 0.25 * _ETA * (1 + _XI * xi) * (2.0 / hz[:, None])
    r = r0 + 0.5 * hr * (1 + xi)
    b = np.zeros((len(r0), 4, 8))
    b[:, 0, 0::2] = dn_dr                      # e_rr
    b[:, 1, 1::2] = dn_dz                      # e_zz
    b[:, 2, 0::2] = n[None, :] / r[:, None]    # e_tt = u_r / r
    b[:, 3, 0::2] = dn_dz                      # g_rz
    b[:, 3, 1::2] = dn_dr
    return b, r


def stiffness(mesh: Mesh, modulus_kpa: np.ndarray | float, nu: float,
              integration: str = "bbar") -> sp.csr_matrix:
    """Global stiffness (2 DOFs a node: u_r at 2 n, u_z at 2 n + 1), in mN/mm.

    ``modulus_kpa`` is one value or one per element. ``integration``: "bbar" (the default:
    the element's mean dilatation, exact for a uniform pressure), "selective" (volumetric part
    at the centre only: no locking, but wrong nodal pressures on a graded mesh, see the module
    docstring) or "full" (2 x 2 everywhere: locks). The last two are kept to show what the
    tests can see.
    """
    if not 0.0 <= nu < 0.5:
        raise ValueError(f"Poisson's ratio {nu} is outside [0, 0.5)")
    elems = mesh.elements()
    n_e = len(elems)
    e_mod = np.broadcast_to(np.asarray(modulus_kpa, dtype=float), (n_e,))
    if np.any(e_mod <= 0):
        raise ValueError("every element's modulus must be positive")
    shear = e_mod / (2 * (1 + nu))
    bulk = e_mod / (3 * (1 - 2 * nu))
    i = np.arange(n_e) % mesh.nr
    j = np.arange(n_e) // mesh.nr
    r0, hr, hz = mesh.r[i], np.diff(mesh.r)[i], np.diff(mesh.z)[j]
    m = np.array([1.0, 1.0, 1.0, 0.0])
    d_dev = np.diag([2.0, 2.0, 2.0, 1.0]) - (2.0 / 3.0) * np.outer(m, m)  # times the shear modulus
    k_e = np.zeros((n_e, 8, 8))
    mean_div = np.zeros((n_e, 8))  # integral of div N over the element (2 pi r dA)
    volume = np.zeros(n_e)
    for xi in GAUSS_2:
        for eta in GAUSS_2:
            b, r = _b_matrices(r0, hr, hz, xi, eta)
            w = 2 * np.pi * r * hr * hz / 4.0
            div = b[:, 0] + b[:, 1] + b[:, 2]
            k_e += np.einsum("e,eai,ab,ebj->eij", w * shear, b, d_dev, b)
            if integration == "full":
                k_e += np.einsum("e,ei,ej->eij", w * bulk, div, div)
            mean_div += w[:, None] * div
            volume += w
    if integration == "bbar":
        k_e += np.einsum("e,ei,ej->eij", bulk / volume, mean_div, mean_div)
    elif integration == "selective":
        b, r = _b_matrices(r0, hr, hz, 0.0, 0.0)
        div = b[:, 0] + b[:, 1] + b[:, 2]
        k_e += np.einsum("e,ei,ej->eij", 2 * np.pi * r * hr * hz * bulk, div, div)
    elif integration != "full":
        raise ValueError(f"unknown integration {integration!r}")
    dofs = np.empty((n_e, 8), dtype=np.int64)
    dofs[:, 0::2] = 2 * elems
    dofs[:, 1::2] = 2 * elems + 1
    rows = np.broadcast_to(dofs[:, :, None], k_e.shape).ravel()
    cols = np.broadcast_to(dofs[:, None, :], k_e.shape).ravel()
    n_dof = 2 * mesh.n_nodes
    return sp.coo_matrix((k_e.ravel(), (rows, cols)), shape=(n_dof, n_dof)).tocsr()


def edge_integrals(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Along a row of nodes at radii ``r``: the consistent load of a unit pressure on each node
    (2 pi int N_i r dr, mm^2) and the edge mass matrix 2 pi int N_i N_j r dr (sparse, mm^2).

    A Winkler foundation of stiffness k (kPa/mm) on the row is k times that mass matrix; for a
    piecewise k, pass the rows of one piece (both integrals are exact for linear N).
    """
    r1, r2 = r[:-1], r[1:]
    h = r2 - r1
    load = np.zeros(len(r))
    load[:-1] += 2 * np.pi * h * (2 * r1 + r2) / 6
    load[1:] += 2 * np.pi * h * (r1 + 2 * r2) / 6
    m11 = 2 * np.pi * h * (3 * r1 + r2) / 12
    m12 = 2 * np.pi * h * (r1 + r2) / 12
    m22 = 2 * np.pi * h * (r1 + 3 * r2) / 12
    idx = np.arange(len(r) - 1)
    rows = np.concatenate([idx, idx, idx + 1, idx + 1])
    cols = np.concatenate([idx, idx + 1, idx, idx + 1])
    mass = sp.coo_matrix((np.concatenate([m11, m12, m12, m22]), (rows, cols)),
                         shape=(len(r), len(r))).tocsr()
    return load, mass


def profile_force(r: np.ndarray, p: np.ndarray) -> float:
    """2 pi int p r dr of a piecewise-linear profile p(r) given at nodes r (exact), in mN."""
    r1, r2, p1, p2 = r[:-1], r[1:], p[:-1], p[1:]
    return float(2 * np.pi * np.sum((r2 - r1) * (p1 * (2 * r1 + r2) + p2 * (r1 + 2 * r2)) / 6))


def foundation(mesh: Mesh, i_from: int, i_to: int, k_kpa_per_mm: float,
               j: int = 0) -> sp.csr_matrix:
    """Global stiffness of a Winkler foundation on u_z of row j, nodes i_from..i_to inclusive:
    upward traction k times the downward displacement, consistent (exact) integration."""
    _, mass = edge_integrals(mesh.r[i_from:i_to + 1])
    mass = mass.tocoo()
    dofs = 2 * mesh.node(np.arange(i_from, i_to + 1), j) + 1
    n_dof = 2 * mesh.n_nodes
    return sp.coo_matrix((k_kpa_per_mm * mass.data, (dofs[mass.row], dofs[mass.col])),
                         shape=(n_dof, n_dof)).tocsr()


def solve(k: sp.spmatrix, f: np.ndarray, prescribed: dict[int, float],
          ties: Sequence[np.ndarray] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Displacements and reactions of K u = f + reactions under exact constraints.

    ``prescribed`` maps a DOF to its value; each array in ``ties`` is a set of DOFs that share
    one unknown (their reactions sum to zero). Returns (u, reactions = K u - f), in mm and mN.
    """
    n = k.shape[0]
    unknown = -np.ones(n, dtype=np.int64)
    fixed = np.fromiter(prescribed.keys(), dtype=np.int64, count=len(prescribed))
    tied = np.zeros(n, dtype=bool)
    n_red = 0
    for group in ties:
        group = np.asarray(group)
        if tied[group].any() or np.isin(group, fixed).any():
            raise ValueError("a tied DOF is also tied elsewhere or prescribed")
        unknown[group] = n_red
        tied[group] = True
        n_red += 1
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    free &= ~tied
    unknown[free] = n_red + np.arange(free.sum())
    n_red += int(free.sum())
    has = unknown >= 0
    t = sp.csr_matrix((np.ones(has.sum()), (np.flatnonzero(has), unknown[has])), shape=(n, n_red))
    u0 = np.zeros(n)
    u0[fixed] = np.fromiter(prescribed.values(), dtype=float, count=len(prescribed))
    k_red = (t.T @ k @ t).tocsc()
    rhs = t.T @ (f - k @ u0)
    q = spla.splu(k_red).solve(rhs)
    u = t @ q + u0
    return u, k @ u - f
