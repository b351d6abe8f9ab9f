"""Uniform tissue's pressure pattern on one device's face, measured at calibration on uniform sheets.

The pressure contrast (``feedback.pressure_contrast``) divides each taxel's
total force by what uniform tissue would give there. Beyond a level (the grasp
force) and a plane (a wedge, a thickness gradient), what uniform tissue gives is
the jaw's own pattern: the rim carries more than the middle, by how much the
tissue's thickness and stiffness say (on the simulated 16 x 8 jaw the end rows
carry 1.5x the middle under 14 mm of 6 kPa, and 3 kPa and 30 kPa sheets of
that thickness differ by 0.3 in log at the rim), and each film keeps what its
equilibration left of its gain. A reference that fits that pattern each hop
needs free shape terms, which a deep lump's broad bump feeds (it raises the
middle as a thinner or stiffer sheet does). Measured on sheets of known
thickness and modulus, the pattern is instead looked up at the grasp's own
thickness (the jaw gap) and modulus (the force ratio), leaving the hop's fit a
level and a plane (docs/pipeline.md, "Pressure contrast").

``UniformPattern.from_forces`` makes it from the sheets' mean total-force maps
with each sheet's thickness and modulus: each map's log, less its own level
and plane, is that sheet's shape; the shapes are kept as their weights on at
most ``MAX_COMPONENTS`` singular vectors, and ``shape_at`` interpolates the
weights linearly in (log thickness, log modulus) between the sheets (the
nearest sheet beyond them). ``misfit`` (per taxel) is what the pattern
interpolated without one sheet leaves on that sheet, rms over the sheets the
others surround: the reference's own model error between sheets (twice their
spacing, so an upper bound), the floor of the contrast's standard error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.spatial import QhullError

from devices.errors import InvalidValueError

MAX_COMPONENTS = 8  # singular vectors kept (each a weight per sheet, interpolated)
MIN_SHEETS = 4
MISFIT_FLOOR = 1e-3  # a pattern never claims uniform tissue closer than this (0.1 %, in log)


def plane_columns(rows: int, cols: int) -> np.ndarray:
    """``(rows*cols, 3)``: a level and a plane along and across the jaw, each in [-1, 1]."""
    i, j = np.indices((rows, cols), dtype=float)
    along = (i - (rows - 1) / 2.0) / max((rows - 1) / 2.0, 1.0)
    across = (j - (cols - 1) / 2.0) / max((cols - 1) / 2.0, 1.0)
    return np.stack([np.ones(rows * cols), along.ravel(), across.ravel()], axis=-1)


@dataclass(frozen=True, eq=False)
class UniformPattern:
    """Uniform tissue's log-force shape beyond a level and plane, by thickness and modulus.

    ``components (n, rows, cols)`` orthonormal shapes; ``weights (sheets, n)`` each sheet's;
    ``thickness_mm``, ``modulus_kpa`` ``(sheets,)`` what the pipeline read of each sheet (the jaw gap's
    thickness, the force ratio's modulus); ``misfit (rows, cols)`` what a sheet left out keeps about the
    pattern (rms, log); measured on a face of ``pitch_mm`` (``hinge_mm`` the jaw's hinge, None parallel);
    ``plane`` the sheets' mean plane in ``plane_columns``' units (a hinged jaw's wedge).
    """

    components: np.ndarray
    weights: np.ndarray
    thickness_mm: np.ndarray
    modulus_kpa: np.ndarray
    misfit: np.ndarray
    pitch_mm: float
    hinge_mm: float | None
    source: str = ""
    plane: tuple[float, float] = (0.0, 0.0)  # the sheets' mean plane (along, across): the jaw's own wedge
    _lookup: tuple = field(default=(), repr=False)

    def __post_init__(self) -> None:
        c = np.asarray(self.components, dtype=float)
        w = np.asarray(self.weights, dtype=float)
        t, e = (np.asarray(v, dtype=float).ravel() for v in (self.thickness_mm, self.modulus_kpa))
        misfit = np.broadcast_to(np.asarray(self.misfit, dtype=float), c.shape[1:] if c.ndim == 3 else ())
        if c.ndim != 3 or not (1 <= c.shape[0] <= MAX_COMPONENTS) or not np.isfinite(c).all():
            raise InvalidValueError(f"a uniform pattern needs 1 to {MAX_COMPONENTS} finite rows x cols shapes, "
                                    f"got shape {c.shape}")
        if w.shape != (len(t), c.shape[0]) or len(e) != len(t) or len(t) < MIN_SHEETS:
            raise InvalidValueError(f"a uniform pattern needs a weight per shape, a thickness and a modulus for "
                                    f"each of at least {MIN_SHEETS} sheets")
        if not (np.isfinite(w).all() and (t > 0).all() and (e > 0).all() and np.isfinite(t).all()
                and np.isfinite(e).all()):
            raise InvalidValueError("a uniform pattern's weights must be finite, its thicknesses and moduli positive")
        if not (np.isfinite(misfit).all() and (misfit > 0).all()):
            raise InvalidValueError("a uniform pattern's misfit must be positive at every taxel")
        for name, v in (("components", c), ("weights", w), ("thickness_mm", t), ("modulus_kpa", e),
                        ("misfit", np.array(misfit))):
            object.__setattr__(self, name, v)
        points = np.column_stack([np.log(t), np.log(e)])
        object.__setattr__(self, "_lookup", (_interpolator(points, w), NearestNDInterpolator(points, w),
                                             points.min(axis=0), points.max(axis=0)))

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.components.shape[1]), int(self.components.shape[2])

    @property
    def sheets(self) -> int:
        return len(self.thickness_mm)

    def shape_at(self, thickness_mm: np.ndarray, modulus_kpa: np.ndarray) -> np.ndarray:
        """``(k, rows, cols)``: uniform tissue's log shape at each of k (thickness, modulus), interpolated
        between the sheets (clamped to their range; the nearest sheet where they do not surround it)."""
        linear, nearest, lo, hi = self._lookup
        points = np.clip(np.column_stack([np.log(np.asarray(thickness_mm, float).ravel()),
                                          np.log(np.asarray(modulus_kpa, float).ravel())]), lo, hi)
        w = linear(points) if linear is not None else np.full((len(points), self.weights.shape[1]), np.nan)
        outside = ~np.isfinite(w).all(axis=1)
        if outside.any():
            w[outside] = nearest(points[outside])
        return np.tensordot(w, self.components, axes=(1, 0))

    def mismatch(self, rows: int, cols: int, pitch_mm: float, hinge_mm: float | None) -> str | None:
        """Why this pattern is not of a face of this geometry (None: it is)."""
        if (rows, cols) != self.shape:
            return f"the uniform pattern is of a {self.shape[0]}x{self.shape[1]} face, this one is {rows}x{cols}"
        if not math.isclose(pitch_mm, self.pitch_mm, rel_tol=1e-6):
            return f"the uniform pattern is of a {self.pitch_mm:g} mm pitch, this face's is {pitch_mm:g} mm"
        if (hinge_mm is None) != (self.hinge_mm is None) or (
                hinge_mm is not None and not math.isclose(hinge_mm, self.hinge_mm, rel_tol=1e-6)):
            def jaw(h):
                return "parallel jaws" if h is None else f"a hinge {h:g} mm behind the face"
            return f"the uniform pattern was measured with {jaw(self.hinge_mm)}, this device has {jaw(hinge_mm)}"
        return None

    @classmethod
    def from_forces(cls, forces_n: Sequence[np.ndarray], thickness_mm: Sequence[float],
                    modulus_kpa: Sequence[float], pitch_mm: float, hinge_mm: float | None = None,
                    source: str = "") -> UniformPattern:
        """The pattern of uniform sheets' mean total forces (each ``(rows, cols)``, every taxel on tissue) and
        each sheet's thickness and modulus as the pipeline reads them."""
        maps = [np.asarray(f, dtype=float) for f in forces_n]
        t, e = np.asarray(thickness_mm, float), np.asarray(modulus_kpa, float)
        if len(maps) < MIN_SHEETS or len(t) != len(maps) or len(e) != len(maps):
            raise InvalidValueError(f"a uniform pattern needs at least {MIN_SHEETS} sheets, each with a thickness "
                                    f"and a modulus, got {len(maps)}")
        shape = maps[0].shape
        if len(shape) != 2 or any(m.shape != shape for m in maps):
            raise InvalidValueError("the uniform sheets' force maps differ in shape")
        for n, m in enumerate(maps):
            if not (np.isfinite(m).all() and (m > 0).all()):
                raise InvalidValueError(f"uniform sheet {n + 1}: every taxel must carry a positive force "
                                        "(the jaw wholly on the sheet)")
        plane = plane_columns(*shape)
        log_force = np.log(np.stack([m.ravel() for m in maps]))
        beta, *_ = np.linalg.lstsq(plane, log_force.T, rcond=None)
        shapes = log_force - (plane @ beta).T
        _u, s, vt = np.linalg.svd(shapes, full_matrices=False)
        count = int(np.clip((s / math.sqrt(shapes.size) >= MISFIT_FLOOR).sum(), 1, min(MAX_COMPONENTS, len(s))))
        components = vt[:count]
        weights = shapes @ components.T
        # each sheet that the others surround, interpolated from them: what the pattern leaves between sheets
        points = np.column_stack([np.log(t), np.log(e)])
        left = []
        for n in range(len(maps)):
            others = np.delete(np.arange(len(maps)), n)
            lookup = _interpolator(points[others], weights[others])
            guess = None if lookup is None else lookup(points[n:n + 1])[0]
            if guess is not None and np.isfinite(guess).all():
                left.append(shapes[n] - guess @ components)
        if not left:
            raise InvalidValueError("no uniform sheet lies between the others (in log thickness and modulus): "
                                    "record sheets around the thicknesses and moduli to be read")
        left = np.stack(left)
        misfit = np.maximum(np.sqrt(np.mean(left * left, axis=0)), MISFIT_FLOOR).reshape(shape)
        return cls(components.reshape(-1, *shape), weights, t, e, misfit, float(pitch_mm), hinge_mm, source,
                   (float(beta[1].mean()), float(beta[2].mean())))


def _interpolator(points: np.ndarray, values: np.ndarray):
    """Linear interpolation over the sheets' (log thickness, log modulus), or None where they lie on a line."""
    try:
        return LinearNDInterpolator(points, values)
    except (QhullError, ValueError):  # fewer than three sheets off one line
        return None


