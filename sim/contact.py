"""Tissue on the sensor face: what each taxel's two films carry when the jaw squeezes a phantom.

The simulator's forward model (docs/simulator.md, "The contact model"), in two
scales that meet at the face:

1. **Within a taxel** (``sim.cell``): the pillar and its annulus resolved under
   the tissue, a Dini-series solution of the taxel's cell. It gives, for the
   modulus the pillars press, the share of the taxel's load on the pillar (the
   force ratio) and the face's own stiffness per area (how far it sinks under
   a pressure). The pattern the pillars impose decays within ~pitch/7 of the
   face, so that is the tissue it senses: the modulus is averaged over the
   taxel's footprint and over depth with the weight exp(-2 k_1 z) of the
   pattern's strain energy (k_1 = 3.832 sqrt(pi)/pitch).
2. **Across the jaw** (``sim.layer``): the whole tissue, inclusions below the
   surface included, as a 3D elastic layer squeezed by the rigid jaw onto the
   face, supported taxel by taxel by that face stiffness. It gives each
   taxel's total force.

Each taxel's pillar force is its total force times its cell's force ratio. It
never imports the calibration (an import-linter contract in pyproject.toml) and
shares no formula with it: what it predicts is physics for the calibration to
measure, checked against an independent elastic solution (tests/elastic).
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import numpy as np
from scipy.special import jn_zeros

from devices.errors import InvalidValueError
from sim.cell import CellTable, cell_table
from sim.layer import LayerModel, layer_mesh
from sim.phantoms import BACKGROUND, OUTSIDE

FIRST_MODE = float(jn_zeros(1, 1)[0])  # j_1,1 = 3.8317: the cell's first Dini mode, k_1 b
SENSING_DEPTH_POINTS = 4  # depths of equal weight under exp(-2 k_1 z)
FOOTPRINT_POINTS = 3  # per side of a taxel, for the modulus its cell senses
ELEMENT_POINTS = 2  # per side of an element, for its modulus (arithmetic mean)


@dataclass(frozen=True)
class FaceGeometry:
    """The sensor face: rows x cols taxels at ``pitch_mm``; each a rigid pillar in a compliant annulus
    (area ratio A annulus/pillar, modulus E_c, height T_c); the pillar's radius is set by pitch and A."""

    rows: int
    cols: int
    pitch_mm: float
    area_ratio: float
    compliant_modulus_kpa: float
    compliant_thickness_mm: float
    hinge_mm: float | None = None  # the jaw's hinge this far behind the face's centre (None: parallel jaws)

    def __post_init__(self) -> None:
        for name in ("pitch_mm", "area_ratio", "compliant_modulus_kpa", "compliant_thickness_mm"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise InvalidValueError(f"{name} must be positive and finite, got {v!r}")
        if self.hinge_mm is not None and not (math.isfinite(self.hinge_mm) and self.hinge_mm > 0):
            raise InvalidValueError(f"hinge_mm must be positive and finite (or None), got {self.hinge_mm!r}")

    @property
    def jaw_tilt_per_mm(self) -> float:
        """How the jaw's squeeze grows along it per mm, relative to the centre's: a jaw closing about a
        hinge H behind the centre squeezes x - x_c + H over H (0: parallel jaws)."""
        return 0.0 if self.hinge_mm is None else 1.0 / self.hinge_mm
        if not (self.rows >= 1 and self.cols >= 1):
            raise InvalidValueError(f"the face needs at least one taxel, got {self.rows}x{self.cols}")

    @property
    def compliant_stiffness_kpa_per_mm(self) -> float:
        """E_c/T_c: the annulus's Winkler stiffness per area."""
        return self.compliant_modulus_kpa / self.compliant_thickness_mm

    @property
    def pillar_radius_mm(self) -> float:
        """The pillar of a cell of equal area to the square taxel: pitch / sqrt(pi (1 + A))."""
        return self.pitch_mm / math.sqrt(math.pi * (1.0 + self.area_ratio))

    @property
    def sensing_decay_per_mm(self) -> float:
        """2 k_1: how fast the strain energy of the pillars' pattern decays with depth (1/mm)."""
        return 2.0 * FIRST_MODE * math.sqrt(math.pi) / self.pitch_mm

    def cell(self, thickness_mm: float) -> CellTable:
        """The taxel cell's force ratio and face stiffness against modulus, under tissue this thick."""
        return cell_table(round(float(thickness_mm), 9), float(self.pitch_mm), float(self.area_ratio),
                          float(self.compliant_stiffness_kpa_per_mm))

    def sensing_depths_mm(self, thickness_mm: float) -> np.ndarray:
        """Depths of equal weight under exp(-2 k_1 z) on [0, T]: where a taxel's ratio looks."""
        c = self.sensing_decay_per_mm
        q = (np.arange(SENSING_DEPTH_POINTS) + 0.5) / SENSING_DEPTH_POINTS
        return -np.log1p(-q * (1.0 - math.exp(-c * thickness_mm))) / c


@dataclass(frozen=True)
class ContactSolution:
    """Per-taxel reactions (N) for a jaw displacement of 1 mm, and the modulus each taxel's cell sensed."""

    rigid_n_per_mm: np.ndarray  # (rows, cols)
    total_n_per_mm: np.ndarray  # (rows, cols)
    sensed_modulus_kpa: np.ndarray  # (rows, cols) what the pillars press (NaN: no tissue)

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


@functools.lru_cache(maxsize=64)
def jaw_contact(phantom, face: FaceGeometry, centre_mm: tuple[float, float]) -> JawContact:
    """The contact of a jaw at a position on a phantom, kept for the 64 most recent (their answers,
    not their factorisations): a jaw moved back, or a second simulator of the same grasp, costs no
    new solve."""
    return JawContact(phantom, face, (float(centre_mm[0]), float(centre_mm[1])))


def _planes(inclusion, thickness_mm: float) -> list[float]:
    """Node planes an inclusion asks for: its top and bottom, its middle, and two in the tissue between
    its top and the face (where a buried lump's load is funnelled to the films)."""
    top, bottom = inclusion.depth_mm, min(inclusion.bottom_mm, thickness_mm)
    gap = [top / 3.0, 2.0 * top / 3.0] if top > 0 else []
    return [*gap, top, 0.5 * (top + bottom), bottom]


class JawContact:
    """The jaw centred at (x, y) on a phantom: the layer meshed and factorised once, solved per variant.

    A variant gives a modulus to everything the phantom paints (``table``: one
    value per inclusion, then the background), times ``scale``: a vessel's pulse,
    stiffened or relaxing tissue. The first solve factorises; the others reuse it.
    Every answer is kept (``jaw_contact`` keeps the contacts of recent positions), and
    solving is serialised, so simulators in several threads may share one.
    """

    def __init__(self, phantom, face: FaceGeometry, centre_mm: tuple[float, float]) -> None:
        self.phantom, self.face = phantom, face
        # a sheet with a thickness gradient: meshed as uniform at the thickness under the jaw's centre, and
        # squeezed with the strain a rigid jaw gives each place of its own thickness (``_jaw_down``)
        t = float(phantom.thickness_at(*centre_mm))
        self.thickness_mm = t
        self._cell = face.cell(t)
        # what each taxel's sensing points and each element's sub-points lie in (paint indices)
        self._taxel_index, self._taxel_xy = self._taxel_paint(centre_mm)
        self.mesh = None  # a jaw off the tissue squeezes nothing: no layer to solve
        self._element_index = np.full((0, 0, 0, 1), OUTSIDE)
        if self.on_tissue:
            cuts = [v for inc in phantom.inclusions for v in _planes(inc, t)]
            self.mesh = layer_mesh(face.rows, face.cols, face.pitch_mm, centre_mm, t, phantom.size_mm, cuts)
            self._element_index = self._element_paint()
        self._model: LayerModel | None = None
        self._solved: dict[tuple, ContactSolution] = {}
        self._lock = threading.Lock()

    def _element_paint(self) -> np.ndarray:
        m = self.mesh
        g = (np.arange(ELEMENT_POINTS) + 0.5) / ELEMENT_POINTS
        sub = [(v[:-1, None] + np.diff(v)[:, None] * g[None, :]) for v in (m.x, m.y, m.z)]
        x = sub[0][:, None, None, :, None, None]
        y = sub[1][None, :, None, None, :, None]
        z = sub[2][None, None, :, None, None, :]
        index = self.phantom.paint(x, y, z)
        return index.reshape(*m.shape, -1)

    def _taxel_paint(self, centre_mm) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        f = self.face
        g = ((np.arange(FOOTPRINT_POINTS) + 0.5) / FOOTPRINT_POINTS - 0.5) * f.pitch_mm
        xc = centre_mm[0] + (np.arange(f.rows) - (f.rows - 1) / 2.0) * f.pitch_mm
        yc = centre_mm[1] + (np.arange(f.cols) - (f.cols - 1) / 2.0) * f.pitch_mm
        x = (xc[:, None] + g[None, :])[:, None, :, None, None]
        y = (yc[:, None] + g[None, :])[None, :, None, :, None]
        z = f.sensing_depths_mm(float(self.phantom.thickness_at(*centre_mm)))[None, None, None, None, :]
        index = self.phantom.paint(x, y, z).reshape(f.rows, f.cols, -1)
        return index, (xc[:, None] + g[None, :], yc[:, None] + g[None, :])

    @property
    def on_tissue(self) -> bool:
        """Whether any taxel touches tissue."""
        return bool((self._taxel_index != OUTSIDE).any())

    def touches(self, inclusion: int) -> bool:
        """Whether inclusion ``inclusion`` lies anywhere in the squeezed tissue (its mesh)."""
        return bool((self._element_index == inclusion).any())

    def contact_area_and_modulus(self) -> tuple[float, float]:
        """The face's area on tissue (mm^2) and the volume-mean small-strain modulus under the jaw (kPa)."""
        f = self.face
        on = self._taxel_index != OUTSIDE
        area = float(on.mean(axis=-1).sum() * f.pitch_mm**2)
        if self.mesh is None:
            return area, 0.0
        under = self.mesh.under_jaw()
        moduli = self._mean(self.base_table(), self._element_index)[under]
        m = self.mesh
        volume = (np.diff(m.x)[:, None, None] * np.diff(m.y)[None, :, None] * np.diff(m.z)[None, None, :])
        volume = np.broadcast_to(volume, m.shape)[under] * (moduli > 0)
        mean = float((moduli * volume).sum() / volume.sum()) if volume.sum() > 0 else 0.0
        return area, mean

    def release(self) -> None:
        """Let the layer's factorisation go (tens of MB); the answers stay, a new variant factorises again."""
        with self._lock:
            self._model = None

    def base_table(self) -> np.ndarray:
        """Modulus of every paint index (inclusions, then the background); a vessel at diastole."""
        p = self.phantom
        return np.array([inc.modulus_kpa for inc in p.inclusions] + [p.modulus_kpa])

    @staticmethod
    def _mean(table: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Mean modulus over the sub-points (last axis) of each cell, off-tissue points left out (0: none on)."""
        off = index == OUTSIDE
        values = np.where(off, 0.0, table[np.where(off, BACKGROUND, index)])  # BACKGROUND = -1: the last
        count = (~off).sum(axis=-1)
        return np.where(count > 0, values.sum(axis=-1) / np.maximum(count, 1), 0.0)

    def solve(self, table: np.ndarray | None = None, scale: float = 1.0) -> ContactSolution:
        """The taxels' reactions per mm of squeeze with the moduli ``table`` (default: the phantom's) x ``scale``."""
        table = self.base_table() if table is None else np.asarray(table, dtype=float)
        table = table * float(scale)
        key = tuple(np.round(table, 12).tolist())
        with self._lock:
            got = self._solved.get(key)
            if got is None:
                got = self._solved[key] = self._solve(table)
            return got

    def _solve(self, table: np.ndarray) -> ContactSolution:
        sensed = self._mean(table, self._taxel_index)  # (rows, cols), 0 off tissue
        if self.mesh is None:
            zero = np.zeros_like(sensed)
            return ContactSolution(zero, zero.copy(), np.full(sensed.shape, np.nan))
        on = sensed > 0
        ratio = np.zeros_like(sensed)
        face_k = np.zeros_like(sensed)
        if on.any():
            ratio[on], face_k[on] = self._cell.lookup(sensed[on])
        elements = self._mean(table, self._element_index)
        cell_k = self._face_cells(face_k)
        if self._model is None:
            self._model = LayerModel(self.mesh, elements, cell_k)
            sinking = self._model.solve(self._jaw_down())
        else:
            sinking = self._model.solve(self._jaw_down(), elements, cell_k)
        total = self._taxel_forces(sinking, face_k)
        return ContactSolution(total * ratio, total, np.where(on, sensed, np.nan))

    def _jaw_down(self) -> np.ndarray:
        """The jaw's displacement at each of its nodes: parallel or hinged (``FaceGeometry.jaw_tilt_per_mm``),
        and on a sheet with a thickness gradient scaled by the thickness under the jaw's centre over the
        local one: the compressive strain d/T(x, y) a rigid jaw imposes on tissue of the local thickness,
        on the mesh of uniform thickness (first order in the gradient; docs/simulator.md)."""
        down = self._model.jaw_pattern(self.face.jaw_tilt_per_mm)
        if self.phantom.thickness_gradient != (0.0, 0.0):
            xs, ys = self._model.jaw_node_xy()
            down = down * self.thickness_mm / np.maximum(self.phantom.thickness_at(xs, ys), 1e-3)
        return down

    def _face_cells(self, face_k: np.ndarray) -> np.ndarray:
        """The face stiffness of each bottom cell of the mesh: the mean over its area of its taxels'."""
        m, f = self.mesh, self.face
        x0, _, y0, _ = m.footprint
        g = (np.arange(4) + 0.5) / 4
        xs = m.x[:-1, None] + np.diff(m.x)[:, None] * g
        ys = m.y[:-1, None] + np.diff(m.y)[:, None] * g
        ti = np.floor((xs - x0) / f.pitch_mm).astype(int)
        tj = np.floor((ys - y0) / f.pitch_mm).astype(int)
        inside_i = (ti >= 0) & (ti < f.rows)
        inside_j = (tj >= 0) & (tj < f.cols)
        k = face_k[np.clip(ti, 0, f.rows - 1)[:, None, :, None], np.clip(tj, 0, f.cols - 1)[None, :, None, :]]
        k = np.where(inside_i[:, None, :, None] & inside_j[None, :, None, :], k, 0.0)
        solid_bottom = self._mean(np.ones(len(self.phantom.inclusions) + 1), self._element_index[:, :, 0]) > 0
        return np.where(solid_bottom, k.mean(axis=(2, 3)), 0.0)

    def _taxel_forces(self, sinking: np.ndarray, face_k: np.ndarray) -> np.ndarray:
        """Each taxel's total force (N per mm of squeeze): its face stiffness times the sinking over its
        on-tissue footprint (bilinear between the mesh's face nodes)."""
        from scipy.interpolate import RegularGridInterpolator

        m, f = self.mesh, self.face
        xs, ys = self._taxel_xy
        w = RegularGridInterpolator((m.x, m.y), sinking, bounds_error=False, fill_value=0.0)
        pts_x = xs[:, None, :, None]
        pts_y = ys[None, :, None, :]
        px, py = np.broadcast_arrays(pts_x, pts_y)
        values = w(np.stack([px.ravel(), py.ravel()], axis=1)).reshape(px.shape)
        on = self.phantom.contains(px, py)
        mean_sinking = np.where(on, values, 0.0).mean(axis=(2, 3))
        return face_k * mean_sinking * f.pitch_mm**2 * 1e-3  # kPa mm^2 = mN -> N

