"""A tissue layer with a buried stiff inclusion on a sensor face: the face pressure's contrast.

Geometry (axisymmetric, mm). The layer 0 < z < T, r < R_dom, lies on the sensor face z = 0
and is squeezed by a rigid probe at z = T moved down by d, covering the whole domain. Its
modulus is E(r, z), any axisymmetric field (a callable); ``layer_with_inclusion`` makes the
common case, a cylinder of radius R_i and height H_i on the axis in background E_b, its near
face at depth D above the sensor face (D = 0: the inclusion touches the face). Poisson's ratio
is one number (0.49 by default).

Boundary conditions:
- face z = 0: zero shear traction; ``face="rigid"``: u_z = 0 (the sensor face as one rigid,
  frictionless plate); ``face="winkler"``: upward traction k times the downward displacement
  (a uniform compliant face, k = E_c / T_c);
- probe z = T: zero shear traction, u_z = -d;
- axis: u_r = 0;
- outer r = R_dom: zero shear traction and either ``outer="array"`` (u_r uniform over the
  boundary, zero net radial force, as in tests/elastic/cell.py) or ``outer="free"`` (traction-
  free). Far from the inclusion both leave the layer in uniaxial stress, p = E_b d / T.

The modulus is evaluated at each element's centre, so a boundary that is not a mesh line is a
staircase at the element size: the interfaces' coordinates are mesh lines (pass them for a
general field as ``r_breaks`` / ``z_breaks``). The face pressure is the reaction at each face
node divided by that node's share of a unit pressure (exact for a uniform pressure); for the
Winkler face it is k w.

Outputs: the face pressure p(r), the far pressure p(R_dom), the contrast p(0) / p(far), and the
pressure averaged over a disc at the axis (a taxel of pitch p: radius p / 2).

Checked (tests/elastic/test_inclusion.py): without an inclusion the pressure is uniform,
E_b d / T, to rounding (contrast 1); the contrast does not depend on the domain radius (5 T
against 10 T) nor on the outer condition, to 1e-4; it falls monotonically with depth.

Measured (``python -m tests.elastic.tables inclusion mesh``): a 60 kPa cylinder R 3, H 3 mm in
6 kPa tissue 12 mm thick, rigid face, R_dom = 10 T; taxel = mean over a disc of radius pitch / 2:

    depth mm  p(0)/p(far)  taxel 1 mm  taxel 3 mm
      0         1.496        1.53        1.78
      1         2.864        2.85        2.77
      2         2.297        2.29        2.22
      4         1.673        1.67        1.62
      6         1.389        1.39        1.37
      8         1.284        1.28        1.27

At depth 0 the axis sees less than at 1 mm: the load gathers at the inclusion's rim (3.1x at
r = 2.8 mm) and the face just outside it is nearly unloaded. Mesh study (nested, Richardson):
order 1.8-2.2, the default (13-19 thousand DOFs, about 0.5-1 s) within 2.3e-3 at depth 0
(1.4958 -> 1.4993) and 7e-4 at 1 mm (2.8638 -> 2.8617).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tests.elastic import axisym

ModulusField = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class LayerMesh:
    """Element size ``fine_mm`` at the face and at every interface, growing by ``growth`` per
    element away from them, up to T / 12 in z and T / 2 in r; ``subdivide`` splits each."""

    fine_mm: float = 0.05
    growth: float = 1.08
    subdivide: int = 1

    def build(self, thickness_mm: float, domain_radius_mm: float, r_breaks: Sequence[float],
              z_breaks: Sequence[float]) -> axisym.Mesh:
        h_z, h_r = thickness_mm / 12.0, thickness_mm / 2.0
        fine = min(self.fine_mm, h_z)
        r_pts = sorted({0.0, *(x for x in r_breaks if 0 < x < domain_radius_mm)})
        z_pts = sorted({0.0, *(x for x in z_breaks if 0 < x < thickness_mm)})
        r = axisym.graded_axis([(x, fine) for x in r_pts] + [(domain_radius_mm, h_r)], h_r,
                               self.growth, self.subdivide)
        z = axisym.graded_axis([(x, fine) for x in z_pts] + [(thickness_mm, h_z)], h_z,
                               self.growth, self.subdivide)
        return axisym.Mesh(r, z)


@dataclass(frozen=True)
class FacePressure:
    """The sensor face's pressure (kPa) at its nodes r_mm, and what the lead compares."""

    r_mm: np.ndarray
    pressure_kpa: np.ndarray
    far_pressure_kpa: float
    total_n: float
    squeeze_mm: float
    n_dof: int

    @property
    def contrast(self) -> float:
        """Pressure on the axis over the far pressure."""
        return float(self.pressure_kpa[0] / self.far_pressure_kpa)

    def disc_average_kpa(self, radius_mm: float) -> float:
        """Mean pressure over the disc r < radius (the piecewise-linear profile, exactly)."""
        if not 0 < radius_mm <= self.r_mm[-1]:
            raise ValueError(f"disc radius {radius_mm} mm is outside the domain")
        r = np.union1d(self.r_mm[self.r_mm < radius_mm], [radius_mm])
        p = np.interp(r, self.r_mm, self.pressure_kpa)
        return axisym.profile_force(r, p) / (np.pi * radius_mm**2)

    def taxel_contrast(self, pitch_mm: float) -> float:
        """Mean pressure over a taxel-sized disc (radius pitch / 2) at the axis, over far."""
        return self.disc_average_kpa(0.5 * pitch_mm) / self.far_pressure_kpa


def layer_with_modulus_field(modulus_kpa: ModulusField, thickness_mm: float,
                             domain_radius_mm: float, nu: float = 0.49, face: str = "rigid",
                             face_stiffness_kpa_per_mm: float | None = None,
                             outer: str = "array", squeeze_mm: float = 0.1,
                             r_breaks: Sequence[float] = (), z_breaks: Sequence[float] = (),
                             mesh: LayerMesh = LayerMesh()) -> FacePressure:
    """Solve the layer (module docstring) for any modulus field E(r, z) in kPa (vectorised)."""
    for name, value in (("thickness_mm", thickness_mm), ("domain_radius_mm", domain_radius_mm),
                        ("squeeze_mm", squeeze_mm)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"layer: {name} must be positive, got {value}")
    if outer not in ("array", "free") or face not in ("rigid", "winkler"):
        raise ValueError(f"layer: unknown outer {outer!r} or face {face!r}")
    grid = mesh.build(thickness_mm, domain_radius_mm, r_breaks, z_breaks)
    rc, zc = grid.centroids()
    e_mod = np.broadcast_to(np.asarray(modulus_kpa(rc, zc), dtype=float), rc.shape)
    k = axisym.stiffness(grid, e_mod, nu)
    n_dof = 2 * grid.n_nodes
    face_nodes = grid.node(np.arange(grid.nr + 1), 0)
    top_dofs = 2 * grid.node(np.arange(grid.nr + 1), grid.nz) + 1
    prescribed = {int(2 * n): 0.0 for n in grid.node(0, np.arange(grid.nz + 1))}
    prescribed.update({int(dof): -squeeze_mm for dof in top_dofs})
    if face == "rigid":
        prescribed.update({int(2 * n + 1): 0.0 for n in face_nodes})
    else:
        if face_stiffness_kpa_per_mm is None or face_stiffness_kpa_per_mm <= 0:
            raise ValueError("layer: a Winkler face needs a positive face_stiffness_kpa_per_mm")
        k = k + axisym.foundation(grid, 0, grid.nr, face_stiffness_kpa_per_mm)
    ties = [2 * grid.node(grid.nr, np.arange(grid.nz + 1))] if outer == "array" else []
    u, reaction = axisym.solve(k, np.zeros(n_dof), prescribed, ties)
    if face == "rigid":
        load, _ = axisym.edge_integrals(grid.r)
        pressure = reaction[2 * face_nodes + 1] / load
    else:
        pressure = -face_stiffness_kpa_per_mm * u[2 * face_nodes + 1]
    r_face = grid.r.copy()
    r_face.flags.writeable = pressure.flags.writeable = False  # cached: shared by callers
    return FacePressure(r_mm=r_face, pressure_kpa=pressure,
                        far_pressure_kpa=float(pressure[-1]),
                        total_n=float(-reaction[top_dofs].sum()) * 1e-3,
                        squeeze_mm=squeeze_mm, n_dof=n_dof)


def cylinder_field(radius_mm: float, depth_mm: float, height_mm: float, inclusion_kpa: float,
                   background_kpa: float) -> ModulusField:
    """E(r, z) of a cylinder r < R, D < z < D + H on the axis in a uniform background."""
    def field(r, z):
        inside = (r < radius_mm) & (z > depth_mm) & (z < depth_mm + height_mm)
        return np.where(inside, inclusion_kpa, background_kpa)
    return field


def sphere_field(radius_mm: float, depth_mm: float, inclusion_kpa: float,
                 background_kpa: float) -> ModulusField:
    """E(r, z) of a sphere of radius R on the axis, its nearest point at depth D above the face
    (a staircase at the element size: refine with ``LayerMesh(fine_mm=...)``)."""
    def field(r, z):
        inside = r**2 + (z - depth_mm - radius_mm) ** 2 < radius_mm**2
        return np.where(inside, inclusion_kpa, background_kpa)
    return field


@functools.lru_cache(maxsize=128)
def layer_with_inclusion(depth_mm: float, radius_mm: float = 3.0, height_mm: float = 3.0,
                         inclusion_modulus_kpa: float = 60.0, background_modulus_kpa: float = 6.0,
                         thickness_mm: float = 12.0, domain_radius_mm: float | None = None,
                         nu: float = 0.49, face: str = "rigid",
                         face_stiffness_kpa_per_mm: float | None = None, outer: str = "array",
                         squeeze_mm: float = 0.1, mesh: LayerMesh = LayerMesh()) -> FacePressure:
    """A cylindrical inclusion (module docstring) in a layer; R_dom defaults to 10 T. Cached."""
    if depth_mm < 0 or depth_mm + height_mm > thickness_mm or radius_mm <= 0 or height_mm <= 0:
        raise ValueError(f"inclusion: depth {depth_mm} mm, height {height_mm} mm and radius "
                         f"{radius_mm} mm do not fit in a {thickness_mm} mm layer")
    for name, value in (("inclusion_modulus_kpa", inclusion_modulus_kpa),
                        ("background_modulus_kpa", background_modulus_kpa)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"inclusion: {name} must be positive, got {value}")
    field = cylinder_field(radius_mm, depth_mm, height_mm, inclusion_modulus_kpa,
                           background_modulus_kpa)
    return layer_with_modulus_field(
        field, thickness_mm, 10.0 * thickness_mm if domain_radius_mm is None else domain_radius_mm,
        nu=nu, face=face, face_stiffness_kpa_per_mm=face_stiffness_kpa_per_mm, outer=outer,
        squeeze_mm=squeeze_mm, r_breaks=(radius_mm,), z_breaks=(depth_mm, depth_mm + height_mm),
        mesh=mesh)
