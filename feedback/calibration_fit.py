"""Fitting the calibrated curve to calibration data (bounded weighted least squares).

The paper does not give T_c, so s (and the flexibility kappa, bounded) are
fitted to calibration measurements; the result carries everything needed to
judge the fit (uncertainties, residual per sample, RMS) and the measurable range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from devices.errors import InvalidValueError
from feedback.calibrated_curve import CalibratedCurve
from feedback.calibration_data import CalibrationData, CalibrationSample
from feedback.model import solve_sensor
from feedback.reading import CurveUncertainty
from feedback.thickness_law import ThicknessLaw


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
    """Result of ``fit_calibration``: parameters, uncertainties, residuals, the thickness law and the curve."""

    data: CalibrationData
    s_per_kpa: float
    flexibility: float
    s_per_kpa_se: float
    flexibility_se: float
    correlation: float
    flexibility_at_bound: bool
    chi2: float
    dof: int
    rms_ratio_error: float  # plain RMS of the ratio residuals
    ratio_scatter: float  # sqrt(sum r^2 / dof): the scatter a new sample has about the curve
    modulus_range_kpa: tuple[float, float]
    residuals: tuple[SampleResidual, ...]
    thickness_law: ThicknessLaw
    curve: CalibratedCurve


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


DEPTH_BOUNDS_MM = (1e-3, 1e4)  # the sensing depth D: from far below any tissue to the paper's law


def _fit(data: CalibrationData) -> CalibrationFit:
    """Fit s, kappa and (with samples of several thicknesses) the sensing depth D.

    Bounded weighted least squares, effective variance (docs/model.md). Residual
    i is (FR_i - FR(E_eq,i)) / sigma_i, E_eq,i = E_mid,i T_eff(T_ref)/T_eff(T_i)
    (``feedback.thickness_law``), sigma_i^2 = (dFR/dE(E_eq,i) * u_i)^2 +
    ratio_sd^2, u_i the uniform-interval standard uncertainty of sample i's
    modulus (scaled alike). Parameter covariance is (J^T J)^-1 scaled by the
    reduced chi^2 when that exceeds 1 (the scatter then says more than the
    stated uncertainties).
    """
    t_ref = data.tissue_thickness_mm
    thick = np.array([data.sample_thickness_mm(s) for s in data.samples])
    mid0 = np.array([s.modulus_mid_kpa for s in data.samples])
    sd0 = np.array([s.modulus_sd_kpa for s in data.samples])
    measured = np.array([s.force_ratio for s in data.samples])
    if not np.all(np.isfinite(measured)):
        raise InvalidValueError("some samples have a recording but no measured force ratio yet "
                                "(palpate calibrate measures them)")
    several = bool(np.ptp(thick) > 1e-9 * thick.max())
    k_lo, k_hi = data.flexibility_bounds
    d_lo, d_hi = (math.log(v) for v in DEPTH_BOUNDS_MM)

    def law(params) -> ThicknessLaw:
        if not several:
            return ThicknessLaw.paper(t_ref)
        return ThicknessLaw("calibrated", t_ref, math.exp(params[2]))

    def model_and_sigma(params):
        s, kappa = math.exp(params[0]), params[1]
        scale = 1.0 / law(params).factor(thick)  # E_eq = E T_eff(T_ref)/T_eff(T)
        mid, sd_e = mid0 * scale, sd0 * scale
        fr = _model_ratio(mid, s, kappa, data)
        slope = (_model_ratio(mid * 1.001, s, kappa, data)
                 - _model_ratio(mid * 0.999, s, kappa, data)) / (0.002 * mid)
        return fr, np.sqrt((slope * sd_e) ** 2 + data.ratio_sd ** 2), scale

    def residuals(params):
        fr, sd, _ = model_and_sigma(params)
        return (measured - fr) / sd

    # Parameters (ln s, kappa[, ln D]): s spans decades, kappa and D are bounded. s and kappa are
    # strongly correlated (a stiffer beam mimics a stiffer tissue), so start from a few kappa (and
    # D) and keep the best; 3-point differences keep the valley's Jacobian clean.
    # s0: the rigid-indenter closed form solved for s on the pooled data.
    fr_ok = np.clip(measured, 1.0 / (1.0 + data.area_ratio) + 1e-3, 1 - 1e-3)
    lam_guess = (fr_ok * (1 + data.area_ratio) - 1) / (1 - fr_ok)
    ln_s0 = math.log(float(np.median(lam_guess / mid0)))
    depth_starts = ([math.log(0.05 * thick.min()), math.log(t_ref), math.log(50.0 * thick.max())]
                    if several else [None])

    def fit_from(kappa0: float, ln_d0: float | None):
        x0 = [ln_s0, kappa0]
        lo, hi = [ln_s0 - 20.0, k_lo], [ln_s0 + 20.0, k_hi]
        if ln_d0 is not None:
            x0.append(min(max(ln_d0, d_lo + 1e-6), d_hi - 1e-6))
            lo.append(d_lo)
            hi.append(d_hi)
        return least_squares(residuals, np.array(x0), bounds=(lo, hi), jac="3-point", diff_step=1e-4,
                             xtol=1e-12, ftol=1e-12, gtol=1e-12)

    # the flexibilities from the middle depth, then the other depths from the best flexibility
    tries = [fit_from(k_lo + t * (k_hi - k_lo), depth_starts[len(depth_starts) // 2])
             for t in (0.0, 0.01, 0.05, 0.5)]
    kappa_best = float(min(tries, key=lambda r: r.cost).x[1])
    tries += [fit_from(kappa_best, d) for i, d in enumerate(depth_starts) if i != len(depth_starts) // 2]
    best = min(tries, key=lambda r: r.cost)
    s_fit, kappa_fit = math.exp(float(best.x[0])), float(best.x[1])
    chi2 = float(2.0 * best.cost)

    def pinned(i: int, lo_b: float, hi_b: float) -> bool:
        span = hi_b - lo_b
        return bool(best.active_mask[i] != 0 or best.x[i] <= lo_b + 1e-6 * span or best.x[i] >= hi_b - 1e-6 * span)

    at_bound = pinned(1, k_lo, k_hi)
    depth_pinned = several and pinned(2, d_lo, d_hi)
    free = [0] + ([] if at_bound else [1]) + ([2] if several and not depth_pinned else [])
    dof = max(len(data.samples) - len(free), 1)
    jac = best.jac[:, free] * np.array([1.0 / s_fit if i == 0 else 1.0 for i in free])  # d/d(ln s) -> d/ds
    # a parameter at its bound is not estimated from the curvature there: the others' errors
    # are computed with it held, and it has none
    cov = np.linalg.pinv(jac.T @ jac) * max(1.0, chi2 / dof)
    s_se = float(math.sqrt(cov[0, 0]))
    if at_bound:
        kappa_se, corr = float("nan"), float("nan")
    else:
        kappa_se = float(math.sqrt(cov[1, 1]))
        corr = float(cov[0, 1] / (s_se * kappa_se)) if s_se > 0 and kappa_se > 0 else float("nan")
    bounds2 = ([ln_s0 - 20.0, k_lo], [ln_s0 + 20.0, k_hi])
    independent, depth_upper = _depth_profile(residuals, best, bounds2, chi2, dof) if several else (False, math.inf)
    thickness_law = _thickness_law(data, best.x, cov, free, independent, depth_upper, thick)

    rng = _measurable_range(data.area_ratio, s_fit, kappa_fit, data.elements_per_region,
                            data.ratio_resolution)
    fitted, sig, scale = model_and_sigma(best.x)
    rms = float(np.sqrt(np.mean((measured - fitted) ** 2)))
    scatter = float(np.sqrt(np.sum((measured - fitted) ** 2) / dof))
    equivalent = mid0 * scale
    uncertainty = CurveUncertainty(ratio_scatter=scatter, s_relative_se=s_se / s_fit,
                                   calibrated_range_kpa=(float(equivalent.min()), float(equivalent.max())),
                                   dof=dof)
    curve = CalibratedCurve(data.area_ratio, s_fit, kappa_fit, rng, data.elements_per_region,
                            source=data.title, uncertainty=uncertainty, thickness_law=thickness_law)
    est = curve.invert(measured)
    residual_rows = tuple(
        SampleResidual(sample=smp, fitted_ratio=float(f), residual=float(m - f), sd=float(sd),
                       predicted_modulus_kpa=float(e), flag=int(fl))
        for smp, f, m, sd, e, fl in zip(data.samples, fitted, measured, sig,
                                        np.asarray(est.modulus_kpa) / scale, est.flag, strict=True)
    )
    return CalibrationFit(
        data=data, s_per_kpa=s_fit, flexibility=kappa_fit, s_per_kpa_se=s_se,
        flexibility_se=kappa_se, correlation=corr, flexibility_at_bound=at_bound, chi2=chi2,
        dof=dof, rms_ratio_error=rms, ratio_scatter=scatter, modulus_range_kpa=rng,
        residuals=residual_rows, thickness_law=thickness_law, curve=curve,
    )


def _refit_at_depth(residuals, start, bounds, ln_depth: float):
    """s and kappa refitted with the sensing depth held at exp(ln_depth)."""
    lo, hi = bounds
    x0 = np.clip(start, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    return least_squares(lambda p: residuals(np.array([p[0], p[1], ln_depth])), x0, bounds=(lo, hi),
                         jac="3-point", diff_step=1e-4, xtol=1e-10, ftol=1e-10)


def _depth_profile(residuals, best, bounds, chi2: float, dof: int) -> tuple[bool, float]:
    """Whether the data show a thickness dependence at all, and the sensing depth's 95 % upper bound.

    By profiling chi^2 over D (s and kappa refitted): no dependence if holding D at its smallest
    (no correction at any thickness calibrated) costs less than 3.84 (times the reduced chi^2 when
    above 1); the bound is the D beyond which chi^2 rises by as much, found by bisection in ln D.
    The curvature's error cannot be used below D: every D far below the tissue fits alike.
    """
    allowed = 3.84 * max(1.0, chi2 / dof)
    start = best.x[:2]

    def excess(ln_d: float) -> float:
        return 2.0 * _refit_at_depth(residuals, start, bounds, ln_d).cost - chi2

    independent = excess(math.log(DEPTH_BOUNDS_MM[0])) < allowed
    lo, hi = float(best.x[2]), math.log(DEPTH_BOUNDS_MM[1])
    if excess(hi) <= allowed:
        return independent, math.inf
    for _ in range(14):  # to 1e-4 of the decades searched
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) <= allowed else (lo, mid)
    return independent, math.exp(hi)


def _thickness_law(data: CalibrationData, x, cov, free, independent: bool, depth_upper: float,
                   thick: np.ndarray) -> ThicknessLaw:
    """The law the fit found: none (no dependence the data can tell), calibrated, or assumed (one thickness)."""
    t_ref = data.tissue_thickness_mm
    if not np.ptp(thick) > 0:
        return ThicknessLaw.paper(t_ref)
    span = (float(thick.min()), float(thick.max()))
    ln_d = float(x[2])
    if independent:
        return ThicknessLaw("none", t_ref, depth_upper, 0.0, span)
    se = float(math.sqrt(cov[free.index(2), free.index(2)])) if 2 in free else 0.0
    if math.isfinite(depth_upper):  # the profile's bound, where it is tighter than the curvature says
        se = min(se, (math.log(depth_upper) - ln_d) / 1.96) if se > 0 else (math.log(depth_upper) - ln_d) / 1.96
    return ThicknessLaw("calibrated", t_ref, math.exp(ln_d), se, span)
