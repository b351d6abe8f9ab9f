"""Where a buried lump is: a smooth peak fitted to the face's excess force, its centre free to lie off the face.

A weighted centroid of the taxels above threshold cannot place a lump beyond
the face's last row: it only averages taxels on the face, so a lump cut off by
the jaw's edge is pulled inwards (a disc 1.1 mm beyond the last row's centre,
2 mm deep, was placed 2.2 mm off). Instead, on one hop's map:

- the excess force over uniform tissue's reference, ``force - force / contrast``
  (N; additive, so it rises monotonically to the jaw's edge over a lump beyond
  it, where the contrast, a ratio over the rim's high uniform force, dips);
- fitted by ``ref (b + a plane) + A (1 + r^2 / s^2)^-1.5``: the reference's
  own level and plane (the contrast's level absorbed part of the lump's lift)
  and a smooth peak whose width ``s`` grows with the lump's depth and size,
  centred anywhere up to ``BEYOND_MM`` beyond the outermost taxels;
- weighted by each taxel's standard error; the centre's uncertainty (1 sd,
  radial) is the fit's covariance, scaled up by the misfit where the shape fits
  worse than the errors say, and ``MODEL_FORM_MM`` in quadrature (the shape is
  not the lump's).

Of the shapes tried on simulated discs and spheres (a Gaussian, this one, each
on the contrast's log and on the excess force, with and without the plane),
this one's worst error was the smallest (docs/pipeline.md, "Locating a buried
lump"). ``centre`` is in taxel units (row, col), as the alert's message gives it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from feedback.types import AlertLocation

BEYOND_MM = 5.0  # the centre may lie this far beyond the outermost taxels' centres (at least 2 taxels)
WIDTH_MM = (0.5, 20.0)  # the peak's width s, mm
OFF_FACE_TAXELS = 0.5  # a centre more than this beyond the outermost taxels' centres is off the face
# the peak's shape is not the lump's: radially, the fit's centre misses by about this much more than its
# covariance says (on the 103 simulated lumps the shape was chosen on, its covariance alone held 30 % of
# the errors within 1 sd; with this in quadrature 72 %, and 93 % within 2 sd; docs/pipeline.md)
MODEL_FORM_MM = 0.7
WINDOW_MM, WINDOW_TAXELS = 12.0, 6  # fitted on the taxels this near the region (all of a 16 x 8 mm face)


@dataclass(frozen=True)
class LumpLocation:
    """A lump's centre (row, col, taxel units, may lie off the face), its 1-sigma radius (mm), how it was
    found (``"fit"`` or ``"centroid"`` when the fit failed), and the face edges it lies beyond."""

    row: float
    col: float
    sd_mm: float
    method: str
    beyond: tuple[str, ...]

    def as_alert_location(self, pitch_mm: float) -> AlertLocation:
        """The alert's ``location`` field: what ``describe`` says, as numbers."""
        return AlertLocation(self.row, self.col, self.row * pitch_mm, self.col * pitch_mm, self.sd_mm,
                             " and ".join(self.beyond) or None, self.method != "fit")

    def describe(self, pitch_mm: float) -> str:
        """``centred at row r, col c (x mm along, y mm across the jaw, +-u mm)``, said to be at the jaw's edge
        when the centre lies off the face."""
        where = (f"centred at row {self.row:.1f}, col {self.col:.1f} ({self.row * pitch_mm:.1f} mm along, "
                 f"{self.col * pitch_mm:.1f} mm across the jaw, \u00b1{self.sd_mm:.1f} mm")
        where += ")" if self.method == "fit" else ", a centroid: the peak's fit failed)"
        return (f"at the jaw's edge, beyond {' and '.join(self.beyond)}: " + where) if self.beyond else where


def centroid(region: np.ndarray, contrast: np.ndarray) -> tuple[float, float]:
    """The contrast-weighted centroid of ``region`` (row, col): the old estimate, the fit's fallback."""
    rows, cols = np.nonzero(region)
    w = np.maximum(contrast[region] - 1.0, 0.0)
    if not w.sum() > 0:
        return float(rows.mean()), float(cols.mean())
    return float((rows * w).sum() / w.sum()), float((cols * w).sum() / w.sum())


def locate_lump(region: np.ndarray, force_n: np.ndarray, contrast: np.ndarray, contrast_se: np.ndarray,
                pitch_mm: float, exclude: np.ndarray | None = None) -> LumpLocation:
    """The centre of the lump whose marked taxels are ``region`` on one hop's map ``(rows, cols)`` of total
    force, contrast and its relative standard error; ``exclude``: taxels of other lumps, left out of the fit."""
    rows, cols = region.shape
    ref = force_n / contrast
    y = force_n - ref
    sd = ref * contrast_se
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(y) & np.isfinite(sd) & (sd > 0) & (ref > 0)
    if exclude is not None:
        ok &= ~exclude | region
    rr, cc = np.nonzero(region)
    reach = max(WINDOW_TAXELS, math.ceil(WINDOW_MM / pitch_mm))  # on a large face only the lump's surroundings
    ok[:max(rr.min() - reach, 0)] = False
    ok[rr.max() + reach + 1:] = False
    ok[:, :max(cc.min() - reach, 0)] = False
    ok[:, cc.max() + reach + 1:] = False
    i, j = np.nonzero(ok)
    if len(i) < 12 or not (region & ok).any():
        return _fallback(region, contrast, rows, cols, pitch_mm)
    y, sd, ref = y[ok], sd[ok], ref[ok]
    u, v = (i - (rows - 1) / 2) / max(rows / 2, 1), (j - (cols - 1) / 2) / max(cols / 2, 1)
    peak = np.unravel_index(np.argmax(np.where(region & ok, contrast, -np.inf)), region.shape)
    beyond = max(2.0, BEYOND_MM / pitch_mm)
    s_lo, s_hi = WIDTH_MM[0] / pitch_mm, WIDTH_MM[1] / pitch_mm

    def residual(p):
        b, pu, pv, a, r0, c0, s = p
        shape = (1.0 + ((i - r0) ** 2 + (j - c0) ** 2) / (s * s)) ** -1.5
        return (ref * (b + pu * u + pv * v) + a * shape - y) / sd

    def jacobian(p):
        _b, _pu, _pv, a, r0, c0, s = p
        di, dj = i - r0, j - c0
        q = (di * di + dj * dj) / (s * s)
        shape = (1.0 + q) ** -1.5
        slope = -1.5 * a * shape / (1.0 + q)  # d(a shape)/dq
        return np.column_stack([ref, ref * u, ref * v, shape, slope * (-2.0 * di / (s * s)),
                                slope * (-2.0 * dj / (s * s)), slope * (-2.0 * q / s)]) / sd[:, None]

    start = [0.0, 0.0, 0.0, max(float(force_n[peak] - ref[np.flatnonzero((i == peak[0]) & (j == peak[1]))[0]]),
                                1e-9), float(peak[0]), float(peak[1]), min(max(2.0 / pitch_mm, s_lo), s_hi)]
    lo = [-np.inf, -np.inf, -np.inf, 0.0, -beyond, -beyond, s_lo]
    hi = [np.inf, np.inf, np.inf, np.inf, rows - 1 + beyond, cols - 1 + beyond, s_hi]
    try:
        fit = least_squares(residual, start, jac=jacobian, bounds=(lo, hi), x_scale="jac", max_nfev=200)
    except (ValueError, np.linalg.LinAlgError):
        return _fallback(region, contrast, rows, cols, pitch_mm)
    if not (fit.success and np.all(np.isfinite(fit.x)) and fit.x[3] > 0):
        return _fallback(region, contrast, rows, cols, pitch_mm)
    dof = max(len(y) - len(start), 1)
    cov = np.linalg.pinv(fit.jac.T @ fit.jac) * max(1.0, float(fit.fun @ fit.fun) / dof)
    sd_mm = math.hypot(math.sqrt(max(cov[4, 4], 0.0)) * pitch_mm, math.sqrt(max(cov[5, 5], 0.0)) * pitch_mm,
                       MODEL_FORM_MM)
    r0, c0 = float(fit.x[4]), float(fit.x[5])
    return LumpLocation(r0, c0, sd_mm, "fit", _beyond(r0, c0, rows, cols))


def _fallback(region, contrast, rows, cols, pitch_mm) -> LumpLocation:
    r0, c0 = centroid(region, contrast)
    rr, cc = np.nonzero(region)
    spread = math.hypot(float(np.ptp(rr)), float(np.ptp(cc))) / 2 * pitch_mm  # the region's half extent
    return LumpLocation(r0, c0, max(spread, pitch_mm), "centroid", _beyond(r0, c0, rows, cols))


def _beyond(r0: float, c0: float, rows: int, cols: int) -> tuple[str, ...]:
    out = []
    if r0 < -OFF_FACE_TAXELS:
        out.append("row 0")
    elif r0 > rows - 1 + OFF_FACE_TAXELS:
        out.append(f"row {rows - 1}")
    if c0 < -OFF_FACE_TAXELS:
        out.append("col 0")
    elif c0 > cols - 1 + OFF_FACE_TAXELS:
        out.append(f"col {cols - 1}")
    return tuple(out)
