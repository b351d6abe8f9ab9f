"""The calibrated curve's tables: tissue modulus (kPa) <-> force ratio, forward and inverse.

``CalibratedCurve`` is the 2D model with lam proportional to the tissue modulus,
FR(E_s) = model(lam = s*E_s, A, kappa), as a precomputed monotone table for the
forward curve and one for its inverse on a uniform grid in ratio space, so
inverting is arithmetic indexing plus one linear interpolation, never a root
find, never extrapolated. ``feedback.calibration`` fits and loads its parameters.

A curve is built whole: what the readings need besides the table, its own
uncertainty (``feedback.reading.CurveUncertainty``), its equilibration and its
thickness law (``feedback.thickness_law``), are constructor arguments.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from devices.errors import InvalidValueError
from feedback.equilibration import Equilibration
from feedback.model import DEFAULT_ELEMENTS_PER_REGION, solve_sensor
from feedback.reading import CurveUncertainty
from feedback.thickness_law import ThicknessLaw
from feedback.types import Flag
from feedback.uniform_pattern import UniformPattern

_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower

FORWARD_NODES = 2049  # model solves, uniform in u = lam/(1 + lam)
DENSE_NODES = 65537  # forward table after monotone cubic refinement
INVERSE_NODES = 16385  # inverse table, uniform in force ratio
CHUNK = 1 << 15  # taxels per block in invert: keeps temporaries in cache


@dataclass(frozen=True)
class ModulusEstimate:
    """Inverse of the curve: modulus and interval (kPa, NaN where flag != OK) and a Flag code.

    The arrays are read-only (without a ratio_se, lo and hi are the modulus array itself).
    """

    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray


def _forward_table(area_ratio: float, s_per_kpa: float, flexibility: float, elements: int):
    """Force ratio on a dense grid uniform in u = lam/(1 + lam) in [0, 1] (u = 1 is lam = inf).

    The model is solved on FORWARD_NODES points and refined with a monotone cubic
    (PCHIP) to DENSE_NODES, so linear interpolation of the dense table is accurate
    to ~1e-9 in ratio.
    """
    u = np.linspace(0.0, 1.0, FORWARD_NODES)
    lam = u[:-1] / (1.0 - u[:-1])
    fr = np.empty(FORWARD_NODES)
    for start in range(0, lam.size, 256):
        part = lam[start:start + 256]
        fr[start:start + part.size] = solve_sensor(part, area_ratio, flexibility, elements).force_ratio
    fr[-1] = 1.0  # lam = inf: the compliant foundation vanishes, the rigid part carries all
    if not np.all(np.diff(fr) > 0):
        raise InvalidValueError(
            "the force-ratio curve is not strictly increasing for these parameters "
            f"(area_ratio={area_ratio:g}, flexibility={flexibility:g})"
        )
    u_dense = np.linspace(0.0, 1.0, DENSE_NODES)
    fr_dense = PchipInterpolator(u, fr)(u_dense)
    fr_dense[0], fr_dense[-1] = fr[0], fr[-1]  # the solved end points, exactly
    return u_dense, fr_dense


def _slopes(table: np.ndarray) -> np.ndarray:
    d = np.empty_like(table)
    d[:-1] = np.diff(table)
    d[-1] = 0.0
    return d


class _Workspace:
    """Scratch arrays for one block of ``CalibratedCurve.invert``."""

    def __init__(self, size: int):
        self.size = size
        self.off, self.tmp, self.res = np.empty(size), np.empty(size), np.empty(size)
        self.raw, self.p, self.f = (np.empty(size, np.float32) for _ in range(3))
        self.i = np.empty(size, np.intp)
        self.i8 = np.empty(size, np.int8)
        self.below, self.above, self.nan = (np.empty(size, bool) for _ in range(3))


class CalibratedCurve:
    """FR(E_s) = model(lam = s_per_kpa*E_s, area_ratio, flexibility), forward and inverse.

    ``modulus_range_kpa`` is the measurable range; ``ratio_range`` its image. The
    inverse flags a ratio below ``ratio_range`` as softer than measurable and one
    above it as stiffer than measurable, and never extrapolates. ``uncertainty``,
    ``equilibration``, ``thickness_law`` and ``contrast_pattern`` are what the
    calibration knows of its error, of the device's films, of how thickness
    enters and of uniform tissue's pressure pattern on the face (default: none
    known, no equilibration, the paper's law assumed at 3 mm, no pattern: the
    pressure contrast fits the jaw's rim each hop).
    """

    def __init__(self, area_ratio: float, s_per_kpa: float, flexibility: float,
                 modulus_range_kpa: tuple[float, float],
                 elements_per_region: int = DEFAULT_ELEMENTS_PER_REGION, source: str = "", *,
                 uncertainty: CurveUncertainty | None = None, equilibration: Equilibration | None = None,
                 thickness_law: ThicknessLaw | None = None, contrast_pattern: UniformPattern | None = None):
        if not (math.isfinite(s_per_kpa) and s_per_kpa > 0):
            raise InvalidValueError(f"s_per_kpa must be positive and finite, got {s_per_kpa!r}")
        lo, hi = (float(v) for v in modulus_range_kpa)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise InvalidValueError(f"modulus_range_kpa must satisfy 0 < lo < hi, got {modulus_range_kpa!r}")
        self.area_ratio = float(area_ratio)
        self.s_per_kpa = float(s_per_kpa)
        self.flexibility = float(flexibility)
        self.elements_per_region = int(elements_per_region)
        self.modulus_range_kpa = (lo, hi)
        self.source = source
        self.uncertainty = uncertainty or CurveUncertainty()
        self.equilibration = equilibration
        self.contrast_pattern = contrast_pattern  # uniform tissue's pressure pattern on this device's face
        self.thickness_law = thickness_law or ThicknessLaw.paper(3.0)
        u, fr = _forward_table(self.area_ratio, self.s_per_kpa, self.flexibility,
                               self.elements_per_region)
        self._fwd_scale = float(u.size - 1)
        self._fwd = fr
        self._fwd_slope = _slopes(fr)
        r_lo, r_hi = self._forward_scalar(lo), self._forward_scalar(hi)
        self.ratio_range = (r_lo, r_hi)
        # Inverse: modulus on a uniform ratio grid. u(ratio) by interpolating the
        # dense monotone forward table, then E = u/(1 - u)/s.
        ratio_grid = np.linspace(r_lo, r_hi, INVERSE_NODES)
        u_grid = np.interp(ratio_grid, fr, u)
        modulus = u_grid / (1.0 - u_grid) / self.s_per_kpa
        modulus[0], modulus[-1] = lo, hi
        self._inv = modulus
        self._inv_slope = _slopes(modulus)
        self._inv_scale = (INVERSE_NODES - 1) / (r_hi - r_lo)
        self._inv_top = float(INVERSE_NODES - 1)

    def with_equilibration(self, equilibration: Equilibration | None) -> CalibratedCurve:
        """The same curve with another device's equilibration (the tables are shared, not rebuilt)."""
        other = copy.copy(self)
        other.equilibration = equilibration
        return other

    def __repr__(self) -> str:
        return (f"CalibratedCurve(area_ratio={self.area_ratio:g}, s_per_kpa={self.s_per_kpa:.6g}, "
                f"flexibility={self.flexibility:.6g}, modulus_range_kpa=({self.modulus_range_kpa[0]:.4g}, "
                f"{self.modulus_range_kpa[1]:.4g}))")

    def _forward_scalar(self, modulus_kpa: float) -> float:
        return float(self.force_ratio(np.array([modulus_kpa]))[0])

    def force_ratio(self, modulus_kpa) -> np.ndarray:
        """Force ratio of tissue of the given modulus (kPa, >= 0, any shape; inf gives 1, NaN gives NaN)."""
        e = np.asarray(modulus_kpa, dtype=float)
        if np.any(e < 0):
            raise InvalidValueError("modulus_kpa must be >= 0")
        lam = self.s_per_kpa * e
        p = np.atleast_1d((1.0 - 1.0 / (1.0 + lam)) * self._fwd_scale)  # u = lam/(1+lam), inf -> 1
        nan = np.isnan(p)
        p[nan] = 0.0
        i = np.minimum(p.astype(np.intp), self._fwd.size - 1)
        out = self._fwd[i] + (p - i) * self._fwd_slope[i]
        out[nan] = np.nan
        return out.reshape(e.shape)

    def _lookup(self, offset: np.ndarray, out: np.ndarray, w: _Workspace) -> np.ndarray:
        """Modulus by linear interpolation of the inverse table at ratio - ratio_range[0] = offset.

        Offsets below 0 give the range's low end, above its span the high end, NaN
        gives NaN. The grid is uniform in ratio, so the cell is arithmetic (no
        search); the cell position is float32 (1e-3 of a cell, ample) to halve the
        work. Returns that position before clipping, for the flags.
        """
        m = offset.size
        raw, p, f, i, tmp = w.raw[:m], w.p[:m], w.f[:m], w.i[:m], w.tmp[:m]
        np.multiply(offset, self._inv_scale, out=raw, casting="same_kind")
        np.clip(raw, np.float32(0.0), np.float32(self._inv_top), out=p)
        np.floor(p, out=f)
        np.subtract(p, f, out=p)
        i[...] = f  # NaN casts to an arbitrary index, clipped by take; its fraction keeps the NaN
        np.take(self._inv_slope, i, out=out, mode="clip")
        np.multiply(out, p, out=out)
        np.take(self._inv, i, out=tmp, mode="clip")
        np.add(out, tmp, out=out)
        return raw

    def invert(self, ratio, ratio_se=None) -> ModulusEstimate:
        """Modulus (kPa) for each force ratio, with an interval from ratio_se; never extrapolates.

        Any input shape. NaN ratio -> NO_READING; below ``ratio_range`` ->
        SOFTER_THAN_MEASURABLE; above -> STIFFER_THAN_MEASURABLE; modulus, lo and hi
        are NaN wherever the flag is not OK. The interval is invert(ratio -/+ se),
        clipped to the measurable range; without ratio_se it has zero width; a NaN
        se (unknown) gives the whole measurable range. Works in cache-sized blocks.
        """
        r = np.asarray(ratio, dtype=float)
        shape = r.shape
        r = np.ascontiguousarray(r.reshape(-1))
        se = None
        if ratio_se is not None:
            try:
                se = np.asarray(ratio_se, dtype=float)
                if se.shape != shape:
                    se = np.broadcast_to(se, shape)
            except ValueError:
                raise InvalidValueError(
                    f"ratio_se has shape {np.shape(ratio_se)}, which does not broadcast to ratio's {shape}"
                ) from None
            se = np.ascontiguousarray(se).reshape(-1)
            if np.any(se < 0):
                raise InvalidValueError("ratio_se must be >= 0")
        n = r.size
        modulus = np.empty(n)
        flag = np.empty(n, dtype=np.int8)
        lo = np.empty(n) if se is not None else None
        hi = np.empty(n) if se is not None else None
        r_lo = self.ratio_range[0]
        parts = 1 if se is None else 3  # with an interval: its ends and the middle in one lookup
        w = _Workspace(min(CHUNK, max(parts * n, parts)))
        step = w.size // parts
        top = np.float32(self._inv_top)
        with np.errstate(invalid="ignore", over="ignore"):
            for start in range(0, n, step):
                stop = min(start + step, n)
                m = stop - start
                fl = flag[start:stop]
                bl, ab, nn = w.below[:m], w.above[:m], w.nan[:m]
                # offsets from the low end: [ratio - se | ratio + se | ratio] (or just the ratio)
                off = w.off[:parts * m]
                mid = off[(parts - 1) * m:]
                np.subtract(r[start:stop], r_lo, out=mid)
                if se is not None:
                    ss = se[start:stop]
                    np.subtract(mid, ss, out=off[:m])
                    np.add(mid, ss, out=off[m:2 * m])
                res = w.res[:parts * m]
                pos = self._lookup(off, res, w)[(parts - 1) * m:]
                out = modulus[start:stop]
                out[...] = res[(parts - 1) * m:]
                if se is not None:
                    lo[start:stop] = res[:m]
                    hi[start:stop] = res[m:2 * m]
                # Flags from the cell position: exact at the low end, to 1e-3 of a
                # cell (~5e-8 in ratio) at the high end.
                if pos.min() >= 0.0 and pos.max() <= top:  # all in range (a NaN fails both)
                    fl[...] = _OK
                    continue
                np.less(pos, 0.0, out=bl)
                np.greater(pos, top, out=ab)
                np.isnan(pos, out=nn)
                np.multiply(bl.view(np.int8), np.int8(Flag.SOFTER_THAN_MEASURABLE), out=fl)
                np.multiply(ab.view(np.int8), np.int8(Flag.STIFFER_THAN_MEASURABLE), out=w.i8[:m])
                fl += w.i8[:m]
                fl += nn.view(np.int8)
                np.logical_or(bl, ab, out=bl)
                np.copyto(out, np.nan, where=bl)
        if se is None:
            lo = hi = modulus  # zero-width interval: the same read-only array
        else:
            unknown = np.isnan(se)
            if unknown.any():
                lo[unknown], hi[unknown] = self.modulus_range_kpa
            bad = flag != _OK
            if bad.any():
                lo[bad] = np.nan
                hi[bad] = np.nan
        arrays = [a.reshape(shape) for a in (modulus, lo, hi, flag)]
        for a in arrays:
            a.flags.writeable = False
        return ModulusEstimate(*arrays)


