"""One taxel cell of a sensor array under a tissue layer and a rigid probe: the force ratio.

Geometry (axisymmetric, mm). The square cell of pitch p is replaced by the circle of equal
area, radius b = p / sqrt(pi). The rigid pillar is the disc r < a, a = b / sqrt(1 + A), A the
area ratio of annulus to pillar; the annulus a < r < b is a Winkler foundation of stiffness per
area k_c = E_c / T_c acting on the vertical displacement only. The tissue (modulus E, Poisson's
ratio nu) fills 0 < z < T; the sensor face is z = 0, the rigid probe z = T moves down by d.

Boundary conditions:
- face z = 0: zero shear traction (frictionless); u_z = 0 over the pillar; over the annulus the
  upward traction is k_c times the downward displacement (consistent foundation matrix);
- probe z = T: zero shear traction, u_z = -d;
- axis r = 0: u_r = 0;
- outer r = b, ``outer="array"`` (default): zero shear traction and u_r the same at every node,
  one free unknown, so the net radial force on the boundary is zero. ``outer="confined"``:
  u_r = 0 there.

Why the array condition. A cell of an array under a probe of finite size is not laterally
confined: the tissue over the whole face bulges out at the jaw's edges, so a face of uniform
support gives the layer uniaxial stress, and its force is the series spring
pi b^2 d / (T / E + 1 / k_c). With u_r = 0 at r = b a uniform squeeze is confined compression,
stiffer by (1 - nu) / ((1 + nu)(1 - 2 nu)) = 17.1 at nu = 0.49: that contradicts the series
spring, and the paper's law would never hold. Both are exact properties of the mesh and are
tests. Periodicity of a real square array is approximated by the equal-area circle.

Outputs: the rigid force (the pillar's reaction), the annulus force (the foundation's), their
sum (equal to the probe's reaction: checked), the force ratio rigid / total, and the face
pressure profile, in N and kPa.

Thin-layer limit. For T << a the tissue away from the pillar's edge is a membrane with z-
independent u_r (zero shear on both faces), in-plane equilibrium, and vertical strain -d / T
over the pillar and -(d - w) / T over the annulus. The paper's spring model, the lam law
FR = (1 + lam) / (1 + lam + A) with lam = E T_c / (E_c T), assumes every column in uniaxial
stress; for nu > 0 the columns over pillar and annulus want different lateral expansions, and
the membrane's hoop restraint raises the pillar's stress (a shrink-fit problem). That limit is
``thin_layer_ratio`` (closed form, Lame fields in each region); it equals the lam law at nu = 0
and is above it for nu > 0. The FE solution tends to it as T / a -> 0 (tested).

The outer condition and the ratio. The array and the confined solutions differ by a uniform
lateral strain u_r = C r, u_z = kappa z with sigma_z = 0, which satisfies every other condition
and loads neither the pillar nor the annulus. So the force ratio is the same under both, to
rounding (tested); only the forces change, by 1.6x (100 mm pitch, T = 2 mm) to 8.9x (1 mm
pitch, T = 6 mm, 5 kPa). The array condition is still the one that gives the right forces.

Measured (``python -m tests.elastic.tables cell pitch mesh``; nu = 0.49, A = 11.6, E_c = 24
kPa, T_c = 2.6 mm, default mesh). Force ratio at 1 mm pitch, against the lam law:

    E kPa   T=1    T=2    T=4    T=6    T=8    lam T=1  lam T=8
      5   0.3267 0.3267 0.3267 0.3267 0.3267  0.1173   0.0843
     35   0.7310 0.7310 0.7310 0.7310 0.7310  0.2923   0.1127
    150   0.9185 0.9185 0.9185 0.9185 0.9185  0.5979   0.2072

At 35 kPa, FR(T = 2) / FR(T = 6) by pitch (lam law 1.620 at every pitch; membrane limit 1.698):

    pitch mm   1      3      10     30     100
    FR T=2   0.7310 0.4960 0.3084 0.2558 0.2387
    FR T=6   0.7310 0.4957 0.2717 0.1764 0.1475
    T2/T6    1.000  1.001  1.135  1.450  1.618

Mesh study (every element split in 2 and 4, Richardson): the ratio converges at an observed
order 1.6-1.8; the default mesh (12-17 thousand DOFs, 0.3-0.8 s a solve here) is within 7e-4
of the extrapolated value (35 kPa, T 2, 1 mm pitch: 0.73103, 0.73087, 0.73083 -> 0.73081).
A mesh with 40 instead of 1000 elements per L at the edge is 0.2 % high.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tests.elastic import axisym


@dataclass(frozen=True)
class CellMesh:
    """Mesh density of a cell, relative to the cell's smallest length L = min(a, b - a, T).

    Elements at the pillar's edge (r = a, z = 0) are L / edge_divisions, growing by
    ``growth`` per element away from it, up to min(a, b - a) / far_divisions in r and
    T / far_divisions in z. ``subdivide`` splits every element (for refinement studies).
    """

    edge_divisions: float = 1000.0
    growth: float = 1.12
    far_divisions: float = 16.0
    subdivide: int = 1

    def build(self, pillar_mm: float, cell_mm: float, thickness_mm: float) -> axisym.Mesh:
        length = min(pillar_mm, cell_mm - pillar_mm, thickness_mm)
        h_edge = length / self.edge_divisions
        h_r = min(pillar_mm, cell_mm - pillar_mm) / self.far_divisions
        h_z = thickness_mm / self.far_divisions
        r = axisym.graded_axis([(0.0, h_r), (pillar_mm, h_edge), (cell_mm, h_r)], h_r,
                               self.growth, self.subdivide)
        z = axisym.graded_axis([(0.0, h_edge), (thickness_mm, h_z)], h_z, self.growth,
                               self.subdivide)
        return axisym.Mesh(r, z)


@dataclass(frozen=True)
class CellResult:
    """Forces (N) and face pressure (kPa) of one cell at squeeze d.

    The pressure is given at the face's nodes, piecewise linear between them; the pillar's edge
    r = a appears twice, with the pillar's nodal value and then the annulus' (zero: the face
    there has not moved). Integrated (``axisym.profile_force``) it gives the forces exactly.
    """

    rigid_n: float
    annulus_n: float
    total_n: float
    force_ratio: float
    squeeze_mm: float
    pillar_radius_mm: float
    cell_radius_mm: float
    r_mm: np.ndarray
    pressure_kpa: np.ndarray
    n_dof: int


def cell_geometry(pitch_mm: float, area_ratio: float) -> tuple[float, float]:
    """(pillar radius a, cell radius b) in mm for a square cell of this pitch."""
    cell = pitch_mm / np.sqrt(np.pi)
    return cell / np.sqrt(1.0 + area_ratio), cell


def lam_law_ratio(modulus_kpa, thickness_mm, area_ratio=11.6, compliant_modulus_kpa=24.0,
                  compliant_thickness_mm=2.6):
    """The paper's spring-model force ratio (1 + lam) / (1 + lam + A), lam = E T_c / (E_c T)."""
    lam = np.asarray(modulus_kpa) * compliant_thickness_mm / (
        compliant_modulus_kpa * np.asarray(thickness_mm))
    return (1 + lam) / (1 + lam + area_ratio)


def thin_layer_ratio(modulus_kpa: float, thickness_mm: float, area_ratio: float = 11.6,
                     compliant_modulus_kpa: float = 24.0, compliant_thickness_mm: float = 2.6,
                     nu: float = 0.49, outer: str = "array") -> float:
    """The force ratio's limit for T << a: a membrane over pillar and annulus (module docstring).

    Unknowns, with u_r = C1 r over the pillar, C2 r + C3 / r over the annulus, and the annulus'
    vertical strain e2 (the pillar's is e1 = -d / T): continuity of u_r and of the radial
    stress at r = a, the outer condition at r = b, and the foundation's law over the annulus.
    Independent of the pitch (scale-free once T << a).
    """
    lame = modulus_kpa * nu / ((1 + nu) * (1 - 2 * nu))
    shear = modulus_kpa / (2 * (1 + nu))
    a, b = cell_geometry(1.0, area_ratio)
    k_c = compliant_modulus_kpa / compliant_thickness_mm
    d, t = 1.0, thickness_mm
    e1 = -d / t
    m = 2 * (lame + shear)
    # rows: [C1, C2, C3, e2] = rhs
    rows = [[a, -a, -1 / a, 0.0], [m, -m, 2 * shear / a**2, -lame]]
    rhs = [0.0, -lame * e1]
    if outer == "array":
        rows.append([0.0, m, -2 * shear / b**2, lame])
    elif outer == "confined":
        rows.append([0.0, b, 1 / b, 0.0])
    else:
        raise ValueError(f"unknown outer condition {outer!r}")
    rhs.append(0.0)
    rows.append([0.0, 2 * lame, 0.0, lame + 2 * shear + k_c * t])  # sigma_z2 = -k_c (d + t e2)
    rhs.append(-k_c * d)
    c1, c2, _, e2 = np.linalg.solve(np.array(rows), np.array(rhs))
    stress_pillar = -(lame * (2 * c1 + e1) + 2 * shear * e1)
    stress_annulus = -(lame * (2 * c2 + e2) + 2 * shear * e2)
    rigid = stress_pillar * a**2
    return float(rigid / (rigid + stress_annulus * (b**2 - a**2)))


@functools.lru_cache(maxsize=256)
def cell_solution(modulus_kpa: float, thickness_mm: float, pitch_mm: float,
                  area_ratio: float = 11.6, compliant_modulus_kpa: float = 24.0,
                  compliant_thickness_mm: float = 2.6, nu: float = 0.49,
                  mesh: CellMesh = CellMesh(), outer: str = "array", squeeze_mm: float = 0.1,
                  pillar: str = "rigid") -> CellResult:
    """Solve one cell (module docstring) and return its forces and face pressure.

    ``pillar="winkler"`` replaces the rigid pillar by the annulus' foundation (a uniform face:
    the series-spring check; its rigid force is then 0). Cached: the result and its arrays are
    read-only.
    """
    for name, value in (("modulus_kpa", modulus_kpa), ("thickness_mm", thickness_mm),
                        ("pitch_mm", pitch_mm), ("area_ratio", area_ratio),
                        ("compliant_modulus_kpa", compliant_modulus_kpa),
                        ("compliant_thickness_mm", compliant_thickness_mm),
                        ("squeeze_mm", squeeze_mm)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"cell_solution: {name} must be positive, got {value}")
    if outer not in ("array", "confined") or pillar not in ("rigid", "winkler"):
        raise ValueError(f"cell_solution: unknown outer {outer!r} or pillar {pillar!r}")
    a, b = cell_geometry(pitch_mm, area_ratio)
    grid = mesh.build(a, b, thickness_mm)
    k_tissue = axisym.stiffness(grid, modulus_kpa, nu)
    k_c = compliant_modulus_kpa / compliant_thickness_mm
    face = grid.node(np.arange(grid.nr + 1), 0)
    i_edge = int(np.argmin(np.abs(grid.r - a)))
    first_supported = 0 if pillar == "winkler" else i_edge
    k_found = axisym.foundation(grid, first_supported, grid.nr, k_c)
    n_dof = 2 * grid.n_nodes
    prescribed = {int(2 * n): 0.0 for n in grid.node(0, np.arange(grid.nz + 1))}  # axis
    pillar_dofs = 2 * face[:i_edge + 1] + 1 if pillar == "rigid" else np.array([], dtype=int)
    prescribed.update({int(dof): 0.0 for dof in pillar_dofs})
    top_dofs = 2 * grid.node(np.arange(grid.nr + 1), grid.nz) + 1
    prescribed.update({int(dof): -squeeze_mm for dof in top_dofs})
    outer_dofs = 2 * grid.node(grid.nr, np.arange(grid.nz + 1))
    ties = []
    if outer == "array":
        ties.append(outer_dofs)
    else:
        prescribed.update({int(dof): 0.0 for dof in outer_dofs})
    u, reaction = axisym.solve(k_tissue + k_found, np.zeros(n_dof), prescribed, ties)
    rigid = float(reaction[pillar_dofs].sum())
    annulus = float(-(k_found @ u).sum())
    total = float(-reaction[top_dofs].sum())
    if not np.isclose(total, rigid + annulus, rtol=1e-8, atol=1e-12 * abs(total)):
        raise RuntimeError(f"cell_solution: equilibrium lost ({total} vs {rigid + annulus})")
    r_face, pressure = grid.r.copy(), -k_c * u[2 * face + 1]
    if pillar == "rigid":  # the pillar's edge node twice: the pillar's value, the annulus' (0)
        load_pillar, _ = axisym.edge_integrals(grid.r[:i_edge + 1])
        r_face = np.concatenate([grid.r[:i_edge + 1], grid.r[i_edge:]])
        pressure = np.concatenate([reaction[pillar_dofs] / load_pillar, pressure[i_edge:]])
    r_face.flags.writeable = pressure.flags.writeable = False  # cached: shared by callers
    return CellResult(rigid_n=rigid * 1e-3, annulus_n=annulus * 1e-3, total_n=total * 1e-3,
                      force_ratio=rigid / total, squeeze_mm=squeeze_mm, pillar_radius_mm=a,
                      cell_radius_mm=b, r_mm=r_face, pressure_kpa=pressure,
                      n_dof=n_dof)
