"""The calibrated force-ratio curve: tissue modulus (kPa) <-> force ratio.

The curve is the 2D model with lam proportional to the tissue modulus,
FR(E_s) = model(lam = s*E_s, A, kappa), s = T_c/(E_c*T_s). The paper does not
give T_c, so s (and the flexibility kappa, bounded) are fitted to calibration
measurements: samples with a modulus interval and a measured force ratio
(``resources/calibration/*.toml``, see docs/model.md).

A calibration file records the fitted parameters and everything needed to judge
them (uncertainties, residual per sample, RMS, data source, model version, date)
plus the measurable modulus range. ``load_calibration`` validates it and builds a
``CalibratedCurve``: a precomputed monotone table for the forward curve and for
its inverse on a uniform grid in ratio space, so inverting is arithmetic
indexing plus one linear interpolation, never a root find, never extrapolated.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
from devices.tomlfile import read_toml
from feedback.model import (
    DEFAULT_ELEMENTS_PER_REGION,
    MAX_ELEMENTS_PER_REGION,
    MODEL_VERSION,
    solve_sensor,
)
from feedback.types import Flag

CALIBRATION_FORMAT = "palpate-calibration-1"
DATA_FORMAT = "palpate-calibration-data-1"
FORWARD_NODES = 2049  # model solves, uniform in u = lam/(1 + lam)
DENSE_NODES = 65537  # forward table after monotone cubic refinement
INVERSE_NODES = 16385  # inverse table, uniform in force ratio
CHUNK = 1 << 15  # taxels per block in invert: keeps temporaries in cache
# Upper limit of a fit's flexibility bounds: far above any sensor (docs/model.md: this
# one's kappa is below 1), and where the model still solves cleanly at 16+ elements.
MAX_FLEXIBILITY = 1e4
# Plausibility bounds of a data file: beyond them a fit overflows or divides by ~0.
MIN_AREA_RATIO, MAX_AREA_RATIO = 1e-3, 1e3  # A = A_c/A_r; the paper's sensor has 11.6
MAX_MODULUS_KPA = 1e6  # 1 GPa: stiffer than any tissue or rubber sample
MIN_RATIO_SD = 1e-6  # a force ratio is never known better than this


def default_calibration_path() -> Path:
    from resources import resource_path

    return resource_path("calibration", "default.toml")


# ----------------------------------------------------------------------------- reading TOML


def _read_toml(path: Path) -> dict:
    return read_toml(path)


class _Table:
    """A TOML table read with checks; every error names the file and the dotted key."""

    def __init__(self, data: dict, path: Path, prefix: str = ""):
        self.data, self.path, self.prefix = data, path, prefix

    def _name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def _fail(self, key: str, what: str):
        raise FileFormatError(f"{self.path}: {self._name(key)} {what}")

    def table(self, key: str) -> _Table:
        value = self.data.get(key)
        if not isinstance(value, dict):
            self._fail(key, "is missing (expected a table [" + self._name(key) + "])")
        return _Table(value, self.path, self._name(key) + ".")

    def tables(self, key: str) -> list[_Table]:
        value = self.data.get(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
            self._fail(key, "is missing (expected one or more [[" + self._name(key) + "]] tables)")
        return [_Table(v, self.path, f"{self._name(key)}[{i}].") for i, v in enumerate(value)]

    def string(self, key: str, default: str | None = None) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str):
            self._fail(key, "is missing or not a string")
        return value

    def number(self, key: str, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, default: float | None = None, allow_nan: bool = False) -> float:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self._fail(key, "is missing or not a number")
        value = float(value)
        if allow_nan and math.isnan(value):
            return value
        if not math.isfinite(value):
            self._fail(key, f"must be finite, got {value!r}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self._fail(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            self._fail(key, f"must be <= {hi:g}, got {value:g}")
        return value

    def integer(self, key: str, *, lo: int, hi: int | None = None, default: int | None = None) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self._fail(key, "is missing or not an integer")
        if value < lo:
            self._fail(key, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            self._fail(key, f"must be <= {hi}, got {value}")
        return value

    def boolean(self, key: str) -> bool:
        value = self.data.get(key)
        if not isinstance(value, bool):
            self._fail(key, "is missing or not true/false")
        return value

    def pair(self, key: str, *, lo: float = 0.0, hi: float = math.inf) -> tuple[float, float]:
        value = self.data.get(key)
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
            self._fail(key, "is missing or not a pair of numbers [lo, hi]")
        a, b = float(value[0]), float(value[1])
        if not (math.isfinite(a) and math.isfinite(b) and lo <= a < b <= hi):
            bound = f" <= {hi:g}" if math.isfinite(hi) else ""
            self._fail(key, f"must be finite with {lo:g} <= lo < hi{bound}, got {value!r}")
        return a, b


# ----------------------------------------------------------------------------- calibration data


@dataclass(frozen=True)
class CalibrationSample:
    """One calibration measurement: a modulus interval and the force ratio measured on it."""

    sample_id: str
    modulus_lo_kpa: float
    modulus_hi_kpa: float
    force_ratio: float
    provenance: str

    @property
    def modulus_mid_kpa(self) -> float:
        return 0.5 * (self.modulus_lo_kpa + self.modulus_hi_kpa)

    @property
    def modulus_sd_kpa(self) -> float:
        """Standard uncertainty of a value known only to lie in the interval (uniform, GUM type B)."""
        return 0.5 * (self.modulus_hi_kpa - self.modulus_lo_kpa) / math.sqrt(3.0)


@dataclass(frozen=True)
class CalibrationData:
    """A calibration data file: the sensor's fixed constants, fit settings and samples."""

    path: Path
    title: str
    source: str
    area_ratio: float
    compliant_modulus_kpa: float
    tissue_thickness_mm: float
    ratio_sd: float
    flexibility_bounds: tuple[float, float]
    ratio_resolution: float
    elements_per_region: int
    samples: tuple[CalibrationSample, ...]


def load_calibration_data(path) -> CalibrationData:
    """Read and validate a calibration data file (TOML; format in docs/model.md)."""
    path = Path(path)
    root = _Table(_read_toml(path), path)
    fmt = root.string("format")
    if fmt != DATA_FORMAT:
        raise FileFormatError(f"{path}: format must be {DATA_FORMAT!r}, got {fmt!r}")
    source = root.table("source")
    sensor = root.table("sensor")
    fit = root.table("fit")
    samples = []
    for t in root.tables("sample"):
        lo = t.number("modulus_lo_kpa", lo=0.0, lo_open=True, hi=MAX_MODULUS_KPA)
        hi = t.number("modulus_hi_kpa", lo=0.0, hi=MAX_MODULUS_KPA)
        if hi < lo:
            t._fail("modulus_hi_kpa", f"must be >= modulus_lo_kpa ({lo:g}), got {hi:g}")
        samples.append(CalibrationSample(
            sample_id=t.string("id"),
            modulus_lo_kpa=lo,
            modulus_hi_kpa=hi,
            force_ratio=t.number("force_ratio", lo=0.0, hi=1.0, lo_open=True),
            provenance=t.string("provenance"),
        ))
    if len(samples) < 2:
        raise FileFormatError(f"{path}: sample needs at least 2 [[sample]] tables to fit 2 parameters")
    return CalibrationData(
        path=path,
        title=source.string("title"),
        source=source.string("citation"),
        area_ratio=sensor.number("area_ratio", lo=MIN_AREA_RATIO, hi=MAX_AREA_RATIO),
        compliant_modulus_kpa=sensor.number("compliant_modulus_kpa", lo=0.0, lo_open=True),
        tissue_thickness_mm=sensor.number("tissue_thickness_mm", lo=0.0, lo_open=True),
        ratio_sd=fit.number("ratio_sd", lo=MIN_RATIO_SD, hi=1.0),
        flexibility_bounds=fit.pair("flexibility_bounds", lo=0.0, hi=MAX_FLEXIBILITY),
        ratio_resolution=fit.number("ratio_resolution", lo=0.0, lo_open=True, hi=1.0),
        elements_per_region=fit.integer("elements_per_region", lo=1, hi=MAX_ELEMENTS_PER_REGION,
                                        default=DEFAULT_ELEMENTS_PER_REGION),
        samples=tuple(samples),
    )


# ----------------------------------------------------------------------------- the curve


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
    from scipy.interpolate import PchipInterpolator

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
        self.off, self.sh, self.tmp = np.empty(size), np.empty(size), np.empty(size)
        self.raw, self.p, self.f = (np.empty(size, np.float32) for _ in range(3))
        self.i = np.empty(size, np.intp)
        self.i8 = np.empty(size, np.int8)
        self.below, self.above, self.nan = (np.empty(size, bool) for _ in range(3))


class CalibratedCurve:
    """FR(E_s) = model(lam = s_per_kpa*E_s, area_ratio, flexibility), forward and inverse.

    ``modulus_range_kpa`` is the measurable range; ``ratio_range`` its image. The
    inverse flags a ratio below ``ratio_range`` as softer than measurable and one
    above it as stiffer than measurable, and never extrapolates.
    """

    def __init__(self, area_ratio: float, s_per_kpa: float, flexibility: float,
                 modulus_range_kpa: tuple[float, float],
                 elements_per_region: int = DEFAULT_ELEMENTS_PER_REGION, source: str = ""):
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
                se = np.broadcast_to(np.asarray(ratio_se, dtype=float), shape)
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
        w = _Workspace(min(CHUNK, max(n, 1)))
        top = np.float32(self._inv_top)
        with np.errstate(invalid="ignore", over="ignore"):
            for start in range(0, n, w.size):
                stop = min(start + w.size, n)
                m = stop - start
                off, sh = w.off[:m], w.sh[:m]
                out, fl = modulus[start:stop], flag[start:stop]
                bl, ab, nn = w.below[:m], w.above[:m], w.nan[:m]
                np.subtract(r[start:stop], r_lo, out=off)
                if se is not None:
                    ss = se[start:stop]
                    np.subtract(off, ss, out=sh)
                    self._lookup(sh, lo[start:stop], w)
                    np.add(off, ss, out=sh)
                    self._lookup(sh, hi[start:stop], w)
                pos = self._lookup(off, out, w)
                # Flags from the cell position: exact at the low end, to 1e-3 of a
                # cell (~5e-8 in ratio) at the high end.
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
            bad = flag != Flag.OK
            lo[bad] = np.nan
            hi[bad] = np.nan
        arrays = [a.reshape(shape) for a in (modulus, lo, hi, flag)]
        for a in arrays:
            a.flags.writeable = False
        return ModulusEstimate(*arrays)


# ----------------------------------------------------------------------------- fitting


@dataclass(frozen=True)
class SampleResidual:
    """How one calibration sample sits on the fitted curve."""

    sample: CalibrationSample
    fitted_ratio: float  # FR at the interval's midpoint
    residual: float  # measured - fitted ratio
    sd: float  # effective standard deviation used as its weight
    predicted_modulus_kpa: float  # inverse of the measured ratio (NaN if out of range)
    flag: int

    @property
    def within_interval(self) -> bool:
        return bool(self.sample.modulus_lo_kpa <= self.predicted_modulus_kpa <= self.sample.modulus_hi_kpa)


@dataclass(frozen=True)
class CalibrationFit:
    """Result of ``fit_calibration``: parameters, uncertainties, residuals and the curve."""

    data: CalibrationData
    s_per_kpa: float
    flexibility: float
    s_per_kpa_se: float
    flexibility_se: float
    correlation: float
    flexibility_at_bound: bool
    chi2: float
    dof: int
    rms_ratio_error: float
    modulus_range_kpa: tuple[float, float]
    residuals: tuple[SampleResidual, ...]
    curve: CalibratedCurve

    @property
    def implied_compliant_thickness_mm(self) -> float:
        """T_c = s*E_c*T_s, the thickness the fit implies (the paper does not give it)."""
        return self.s_per_kpa * self.data.compliant_modulus_kpa * self.data.tissue_thickness_mm


def _model_ratio(modulus_kpa, s_per_kpa, flexibility, data: CalibrationData) -> np.ndarray:
    return solve_sensor(s_per_kpa * np.asarray(modulus_kpa, dtype=float), data.area_ratio,
                        flexibility, data.elements_per_region).force_ratio


def _measurable_range(area_ratio, s_per_kpa, flexibility, elements, resolution) -> tuple[float, float]:
    """Moduli where dFR/d(ln E) >= resolution: a ratio resolution resolves the modulus within ~a factor e.

    The curve flattens at both ends (FR -> FR(0) for soft tissue, FR -> 1 for
    stiff), and there the modulus can no longer be told from the ratio.
    """
    log_e = np.linspace(math.log(1e-3), math.log(1e6), 2001) - math.log(s_per_kpa)
    fr = solve_sensor(np.exp(log_e) * s_per_kpa, area_ratio, flexibility, elements).force_ratio
    sensitivity = np.gradient(fr, log_e)
    ok = sensitivity >= resolution
    if not ok.any():
        raise InvalidValueError(
            f"no modulus has dFR/dlnE >= ratio_resolution {resolution:g}: nothing is measurable")
    peak = int(np.argmax(sensitivity))
    lo_i = peak
    while lo_i > 0 and ok[lo_i - 1]:
        lo_i -= 1
    hi_i = peak
    while hi_i < ok.size - 1 and ok[hi_i + 1]:
        hi_i += 1

    def crossing(a: int, b: int) -> float:
        sa, sb = sensitivity[a] - resolution, sensitivity[b] - resolution
        t = sa / (sa - sb) if sa != sb else 0.0
        return math.exp(log_e[a] + t * (log_e[b] - log_e[a]))

    e_lo = crossing(lo_i - 1, lo_i) if lo_i > 0 else math.exp(log_e[0])
    e_hi = crossing(hi_i, hi_i + 1) if hi_i < ok.size - 1 else math.exp(log_e[-1])
    return float(f"{e_lo:.4g}"), float(f"{e_hi:.4g}")


def fit_calibration(data: CalibrationData) -> CalibrationFit:
    """Fit the curve to ``data`` (see ``_fit``); a data set that cannot be fitted names its file."""
    try:
        return _fit(data)
    except InvalidValueError as exc:
        raise InvalidValueError(f"{data.path}: cannot be fitted: {exc}") from None


def _fit(data: CalibrationData) -> CalibrationFit:
    """Fit s and kappa by bounded weighted least squares (effective variance, see docs/model.md).

    Residual i is (FR_i - FR(E_mid,i)) / sigma_i with
    sigma_i^2 = (dFR/dE(E_mid,i) * u_i)^2 + ratio_sd^2, u_i the uniform-interval
    standard uncertainty of sample i's modulus. Parameter covariance is
    (J^T J)^-1 scaled by the reduced chi^2 when that exceeds 1 (the scatter then
    says more than the stated uncertainties).
    """
    from scipy.optimize import least_squares

    mid = np.array([s.modulus_mid_kpa for s in data.samples])
    sd_e = np.array([s.modulus_sd_kpa for s in data.samples])
    measured = np.array([s.force_ratio for s in data.samples])
    k_lo, k_hi = data.flexibility_bounds

    def model_and_sigma(params):
        s, kappa = math.exp(params[0]), params[1]
        fr = _model_ratio(mid, s, kappa, data)
        slope = (_model_ratio(mid * 1.001, s, kappa, data)
                 - _model_ratio(mid * 0.999, s, kappa, data)) / (0.002 * mid)
        return fr, np.sqrt((slope * sd_e) ** 2 + data.ratio_sd ** 2)

    def residuals(params):
        fr, sd = model_and_sigma(params)
        return (measured - fr) / sd

    # Parameters (ln s, kappa): s spans decades, kappa is bounded. The two are
    # strongly correlated (a stiffer beam mimics a stiffer tissue), so start from a
    # few kappa and keep the best; 3-point differences keep the valley's Jacobian clean.
    # s0: the rigid-indenter closed form solved for s on the pooled data.
    fr_ok = np.clip(measured, 1.0 / (1.0 + data.area_ratio) + 1e-3, 1 - 1e-3)
    lam_guess = (fr_ok * (1 + data.area_ratio) - 1) / (1 - fr_ok)
    ln_s0 = math.log(float(np.median(lam_guess / mid)))
    best = None
    for t in (0.0, 0.01, 0.05, 0.5):
        kappa0 = k_lo + t * (k_hi - k_lo)
        res = least_squares(residuals, np.array([ln_s0, kappa0]),
                            bounds=([ln_s0 - 20.0, k_lo], [ln_s0 + 20.0, k_hi]),
                            jac="3-point", diff_step=1e-4, xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if best is None or res.cost < best.cost:
            best = res
    s_fit, kappa_fit = math.exp(float(best.x[0])), float(best.x[1])
    chi2 = float(2.0 * best.cost)
    dof = max(len(data.samples) - 2, 1)
    at_bound = bool(best.active_mask[1] != 0 or kappa_fit <= k_lo + 1e-6 * (k_hi - k_lo)
                    or kappa_fit >= k_hi - 1e-6 * (k_hi - k_lo))
    jac = best.jac * np.array([1.0 / s_fit, 1.0])  # d/d(ln s) -> d/ds
    if at_bound:
        # A parameter at its bound is not estimated from the curvature there: report
        # the uncertainty of s with kappa held fixed, and none for kappa.
        jac = jac[:, :1]
    cov = np.linalg.pinv(jac.T @ jac) * max(1.0, chi2 / dof)
    s_se = float(math.sqrt(cov[0, 0]))
    if at_bound:
        kappa_se, corr = float("nan"), float("nan")
    else:
        kappa_se = float(math.sqrt(cov[1, 1]))
        corr = float(cov[0, 1] / (s_se * kappa_se)) if s_se > 0 and kappa_se > 0 else float("nan")

    rng = _measurable_range(data.area_ratio, s_fit, kappa_fit, data.elements_per_region,
                            data.ratio_resolution)
    curve = CalibratedCurve(data.area_ratio, s_fit, kappa_fit, rng, data.elements_per_region,
                            source=data.title)
    fitted, sig = model_and_sigma(best.x)
    est = curve.invert(measured)
    residual_rows = tuple(
        SampleResidual(sample=smp, fitted_ratio=float(f), residual=float(m - f), sd=float(sd),
                       predicted_modulus_kpa=float(e), flag=int(fl))
        for smp, f, m, sd, e, fl in zip(data.samples, fitted, measured, sig, est.modulus_kpa,
                                        est.flag, strict=True)
    )
    return CalibrationFit(
        data=data, s_per_kpa=s_fit, flexibility=kappa_fit, s_per_kpa_se=s_se,
        flexibility_se=kappa_se, correlation=corr, flexibility_at_bound=at_bound, chi2=chi2,
        dof=dof, rms_ratio_error=float(np.sqrt(np.mean((measured - fitted) ** 2))),
        modulus_range_kpa=rng, residuals=residual_rows, curve=curve,
    )


# ----------------------------------------------------------------------------- calibration files


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def dumps_toml(doc: dict) -> str:
    """A minimal TOML writer: top-level keys, tables of scalars, arrays of tables of scalars."""
    lines: list[str] = []
    scalars = {k: v for k, v in doc.items() if not isinstance(v, dict | list) or (
        isinstance(v, list) and not (v and isinstance(v[0], dict)))}
    for k, v in scalars.items():
        lines.append(f"{k} = {_toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for row in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in row.items()]
    return "\n".join(lines) + "\n"


def calibration_document(fit: CalibrationFit, created: _dt.datetime | None = None) -> dict:
    """The calibration file's content as a TOML-ready dict."""
    created = created or _dt.datetime.now(_dt.UTC).replace(microsecond=0)
    d = fit.data
    return {
        "format": CALIBRATION_FORMAT,
        "model_version": MODEL_VERSION,
        "created": created.isoformat(),
        "data_source": f"{d.path.name}: {d.title}",
        "data_citation": d.source,
        "curve": {
            "area_ratio": d.area_ratio,
            "s_per_kpa": fit.s_per_kpa,
            "flexibility": fit.flexibility,
            "elements_per_region": d.elements_per_region,
            "compliant_modulus_kpa": d.compliant_modulus_kpa,
            "tissue_thickness_mm": d.tissue_thickness_mm,
            "implied_compliant_thickness_mm": fit.implied_compliant_thickness_mm,
        },
        "range": {
            "modulus_kpa": list(fit.modulus_range_kpa),
            "ratio": list(fit.curve.ratio_range),
            "ratio_resolution": d.ratio_resolution,
        },
        "fit": {
            "method": "scipy.optimize.least_squares, effective variance",
            "ratio_sd": d.ratio_sd,
            "flexibility_bounds": list(d.flexibility_bounds),
            "s_per_kpa_se": fit.s_per_kpa_se,
            "flexibility_se": fit.flexibility_se,
            "correlation": fit.correlation,
            "flexibility_at_bound": fit.flexibility_at_bound,
            "chi2": fit.chi2,
            "dof": fit.dof,
            "rms_ratio_error": fit.rms_ratio_error,
        },
        "residual": [
            {
                "id": r.sample.sample_id,
                "modulus_lo_kpa": r.sample.modulus_lo_kpa,
                "modulus_hi_kpa": r.sample.modulus_hi_kpa,
                "measured_ratio": r.sample.force_ratio,
                "fitted_ratio": r.fitted_ratio,
                "residual": r.residual,
                "sd": r.sd,
                "predicted_modulus_kpa": r.predicted_modulus_kpa,
                "flag": Flag(r.flag).name,
                "within_interval": r.within_interval,
            }
            for r in fit.residuals
        ],
    }


def write_calibration(fit: CalibrationFit, path, created: _dt.datetime | None = None) -> Path:
    """Write a calibration file (TOML) and check that it loads back."""
    path = Path(path)
    text = dumps_toml(calibration_document(fit, created))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    try:
        load_calibration(tmp)
    except Exception:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)
    return path


def load_calibration(path=None) -> CalibratedCurve:
    """Read and validate a calibration file (None = the shipped default) and build its curve."""
    path = default_calibration_path() if path is None else Path(path)
    root = _Table(_read_toml(path), path)
    fmt = root.string("format")
    if fmt != CALIBRATION_FORMAT:
        raise FileFormatError(f"{path}: format must be {CALIBRATION_FORMAT!r}, got {fmt!r}")
    version = root.string("model_version")
    if version != MODEL_VERSION:
        raise FileFormatError(
            f"{path}: model_version is {version!r} but this Palpate's model is {MODEL_VERSION!r}; "
            "recalibrate with 'palpate calibrate'")
    created = root.string("created")
    try:
        _dt.datetime.fromisoformat(created)
    except ValueError:
        raise FileFormatError(f"{path}: created must be an ISO 8601 date-time, got {created!r}") from None
    source = root.string("data_source")
    root.string("data_citation")
    curve = root.table("curve")
    rng = root.table("range")
    fit = root.table("fit")
    area_ratio = curve.number("area_ratio", lo=MIN_AREA_RATIO, hi=MAX_AREA_RATIO)
    s_per_kpa = curve.number("s_per_kpa", lo=0.0, lo_open=True)
    flexibility = curve.number("flexibility", lo=0.0)
    elements = curve.integer("elements_per_region", lo=1, hi=MAX_ELEMENTS_PER_REGION)
    for key in ("compliant_modulus_kpa", "tissue_thickness_mm", "implied_compliant_thickness_mm"):
        curve.number(key, lo=0.0, lo_open=True)
    e_lo, e_hi = rng.pair("modulus_kpa", lo=0.0)
    if e_lo <= 0:
        rng._fail("modulus_kpa", f"lower end must be > 0, got {e_lo:g}")
    r_lo, r_hi = rng.pair("ratio", lo=0.0)
    if r_hi > 1:
        rng._fail("ratio", f"must lie in [0, 1], got {[r_lo, r_hi]!r}")
    rng.number("ratio_resolution", lo=0.0, lo_open=True, hi=1.0)
    fit.string("method")
    fit.number("ratio_sd", lo=0.0, lo_open=True)
    fit.pair("flexibility_bounds", lo=0.0)
    fit.number("s_per_kpa_se", lo=0.0)
    fit.number("flexibility_se", lo=0.0, allow_nan=True)
    fit.number("correlation", lo=-1.0, hi=1.0, allow_nan=True)
    fit.boolean("flexibility_at_bound")
    fit.number("chi2", lo=0.0)
    fit.integer("dof", lo=1)
    fit.number("rms_ratio_error", lo=0.0)
    for row in root.tables("residual"):
        row.string("id")
        row.string("flag")
        row.boolean("within_interval")
        for key in ("modulus_lo_kpa", "modulus_hi_kpa", "measured_ratio", "fitted_ratio", "sd"):
            row.number(key, lo=0.0)
        row.number("residual", lo=-1.0, hi=1.0)
        row.number("predicted_modulus_kpa", lo=0.0, allow_nan=True)
    built = CalibratedCurve(area_ratio=area_ratio, s_per_kpa=s_per_kpa, flexibility=flexibility,
                            modulus_range_kpa=(e_lo, e_hi), elements_per_region=elements, source=source)
    # The recorded ratio range must be what this model gives for these parameters.
    got = built.ratio_range
    if not (math.isclose(got[0], r_lo, abs_tol=1e-6) and math.isclose(got[1], r_hi, abs_tol=1e-6)):
        rng._fail("ratio", f"is {[r_lo, r_hi]!r} but the curve gives [{got[0]:.6g}, {got[1]:.6g}] "
                  "for these parameters; recalibrate with 'palpate calibrate'")
    return built
