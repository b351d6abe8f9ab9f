"""From a window's force ratio to a modulus reading with an interval that says what is known.

Kept apart from the windowed slope estimator (``feedback.force_window``): any
estimator that gives a ratio and its standard error feeds this.

The curve is calibrated at a reference thickness; a ratio read on tissue of
thickness T means E = E_ref(ratio) x the calibration's thickness law factor
(``feedback.thickness_law``: the paper's T/T_ref, a measured sensing depth, or
no dependence). The interval combines standard uncertainties (GUM, first
order) in ln E:

- in ratio space, through the curve's slope: the window's slope error, the
  calibration's residual scatter (its samples about the fitted curve, corrected
  for the fit's degrees of freedom) and the equilibration's gain error on both
  films (sqrt 2 times it, relative, on the ratio);
- where the ratio's interval reaches below the curve's softest ratio, the
  interval runs down to 0 (nothing softer can be excluded);
- relative: the curve's scale parameter s (its fitted standard error), the
  thickness (its standard uncertainty over T, times how much the law makes of
  it), the law's own sensing depth, its model form where it was not measured,
  and, beyond the stiffest or softest calibration sample, the distance outside
  them in ln E (such readings are flagged extrapolated).

Each group of terms is expanded by its own coverage factor at the interval's
coverage probability: the calibration's (its scatter, the error of s and of the
sensing depth) by Student's t with the fit's degrees of freedom, the rest by the
normal quantile. Unlike an effective degrees of freedom (Welch-Satterthwaite),
which can narrow an interval when a well-known term is added, this only widens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import t as student_t

from feedback.types import Flag

_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower
_MAX_DOF = 1000  # beyond this Student's t is the normal quantile to < 0.1 %


@dataclass(frozen=True)
class CurveUncertainty:
    """What a calibration knows about its own error (from the calibration file)."""

    ratio_scatter: float = 0.0  # residual ratio scatter about the curve, sqrt(sum r^2 / dof)
    s_relative_se: float = 0.0  # standard error of s over s
    calibrated_range_kpa: tuple[float, float] = (0.0, math.inf)  # softest..stiffest sample, at T_ref
    equilibration_sd: float = 0.0  # relative standard error of one film gain
    dof: int = _MAX_DOF  # the fit's degrees of freedom: of the scatter and of s's error


@dataclass(frozen=True)
class ModulusReading:
    """Per-taxel modulus (kPa) and interval, flag, and whether it lies beyond the calibration samples."""

    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray
    extrapolated: np.ndarray


def coverage_factor(coverage: float, dof) -> np.ndarray:
    """Student's t quantile for a two-sided interval of ``coverage`` with ``dof`` (array; inf: normal)."""
    table = _t_table(float(coverage))
    if np.ndim(dof) == 0:  # one number (each reading's call): the same index in Python, not five numpy calls
        d = float(dof)
        return table[min(max(math.floor(d), 1), _MAX_DOF) if math.isfinite(d) else _MAX_DOF]
    d = np.asarray(dof, dtype=float)
    index = np.where(np.isfinite(d), np.clip(np.floor(d), 1, _MAX_DOF), _MAX_DOF).astype(np.intp)
    return table[index]


_T_TABLES: dict[float, np.ndarray] = {}


def _t_table(coverage: float) -> np.ndarray:
    got = _T_TABLES.get(coverage)
    if got is None:
        q = 0.5 + coverage / 2.0
        got = np.empty(_MAX_DOF + 1)
        got[0] = np.inf
        got[1:] = student_t.ppf(q, np.arange(1, _MAX_DOF + 1))
        got[_MAX_DOF] = float(student_t.ppf(q, np.inf))
        _T_TABLES[coverage] = got
    return got


def read_modulus(curve, ratio, ratio_se, *, thickness_mm, thickness_sd_mm,
                 coverage: float = 0.95) -> ModulusReading:
    """Invert ``curve`` at ``ratio`` (any shape) for tissue ``thickness_mm`` thick (a number or
    one per ratio), with the full interval at ``coverage`` probability."""
    thickness_mm = np.asarray(thickness_mm, dtype=float)
    thickness_sd_mm = np.asarray(thickness_sd_mm, dtype=float)
    u = curve.uncertainty
    law = curve.thickness_law
    r = np.asarray(ratio, dtype=float)
    se = np.asarray(ratio_se, dtype=float)
    if se.shape != r.shape:
        se = np.broadcast_to(se, r.shape)
    spread = u.ratio_scatter**2 + 2.0 * (r * u.equilibration_sd) ** 2
    sigma_r = np.sqrt(se**2 + spread)
    finite = bool(np.isfinite(sigma_r).all())
    sigma0 = sigma_r if finite else np.nan_to_num(sigma_r, nan=0.0)
    rel_t = law.log_slope(thickness_mm) * thickness_sd_mm / thickness_mm
    rel_known = rel_t**2 + law.model_form_term(thickness_mm) ** 2
    rel_calibrated = u.s_relative_se**2 + law.depth_term(thickness_mm) ** 2
    # each group expanded by its own coverage factor: the calibration's terms by Student's t with the
    # fit's degrees of freedom, the rest by the normal quantile (so another known term only widens)
    t_cal = float(coverage_factor(coverage, u.dof))
    z = float(coverage_factor(coverage, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(sigma0 > 0, u.ratio_scatter**2 / np.maximum(sigma0**2, 1e-300), 0.0)
    k = np.sqrt(t_cal**2 * share + z**2 * (1.0 - share))
    est = curve.invert(r, k * sigma0)
    e_ref = np.asarray(est.modulus_kpa, dtype=float)
    flag = np.asarray(est.flag)
    ok = flag == _OK
    soft, stiff = u.calibrated_range_kpa
    with np.errstate(invalid="ignore", divide="ignore"):
        h_lo = np.log(e_ref / np.asarray(est.lo_kpa))
        h_hi = np.log(np.asarray(est.hi_kpa) / e_ref)
        outside = (e_ref > stiff) | (e_ref < soft)
        if outside.any():
            beyond = np.where(e_ref > stiff, np.log(e_ref / stiff),
                              np.where(e_ref < soft, np.log(soft / np.maximum(e_ref, 1e-300)), 0.0))
            extrapolated = ok & (beyond > 0)
            rel_known = rel_known + beyond**2
        else:
            extrapolated = np.zeros(r.shape, dtype=bool)
    k2rel = z**2 * rel_known + t_cal**2 * rel_calibrated
    modulus = e_ref * law.factor(thickness_mm)
    lo = modulus * np.exp(-np.sqrt(h_lo**2 + k2rel))
    hi = modulus * np.exp(np.sqrt(h_hi**2 + k2rel))
    # where the ratio interval reaches past the curve's softest ratio the reading cannot
    # exclude softer tissue: the interval then runs down to 0
    reach = r - k * (sigma_r if finite else np.nan_to_num(sigma_r, nan=np.inf))
    lo[reach <= curve.ratio_range[0]] = 0.0
    if not bool(ok.all()):
        bad = ~ok
        for a in (modulus, lo, hi):
            a[bad] = np.nan
    return ModulusReading(modulus, lo, hi, flag.astype(np.int8, copy=False), extrapolated)
