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
    # Samples of other thicknesses enter at the modulus with the same lam at the reference
    # thickness (lam = E T_c/(E_c T)): E T_ref/T (docs/model.md, "Thickness").
    scale = np.array([data.tissue_thickness_mm / data.sample_thickness_mm(s) for s in data.samples])
    mid = np.array([s.modulus_mid_kpa for s in data.samples]) * scale
    sd_e = np.array([s.modulus_sd_kpa for s in data.samples]) * scale
    measured = np.array([s.force_ratio for s in data.samples])
    if not np.all(np.isfinite(measured)):
        raise InvalidValueError("some samples have a recording but no measured force ratio yet "
                                "(palpate calibrate measures them)")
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
        for smp, f, m, sd, e, fl in zip(data.samples, fitted, measured, sig,
                                        np.asarray(est.modulus_kpa) / scale, est.flag, strict=True)
    )
    return CalibrationFit(
        data=data, s_per_kpa=s_fit, flexibility=kappa_fit, s_per_kpa_se=s_se,
        flexibility_se=kappa_se, correlation=corr, flexibility_at_bound=at_bound, chi2=chi2,
        dof=dof, rms_ratio_error=float(np.sqrt(np.mean((measured - fitted) ** 2))),
        modulus_range_kpa=rng, residuals=residual_rows, curve=curve,
    )
