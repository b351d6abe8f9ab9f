"""From a window's force ratio to a modulus reading with an interval that says what is known.

Kept apart from the windowed slope estimator (``feedback.force_window``): any
estimator that gives a ratio and its standard error feeds this.

The curve is calibrated at a reference thickness T_ref; the model's lam is
E T_c/(E_c T), so a ratio read on tissue of thickness T means the modulus
E = E_ref(ratio) T/T_ref (docs/model.md, "Thickness"). The interval combines, as
standard uncertainties (GUM, first order), in log-modulus:

- in ratio space, through the curve's slope: the window's slope error, the
  calibration's residual scatter (the RMS of its samples about the fitted curve:
  how far a real sample sits from the curve) and the equilibration's gain error
  on both films (sqrt 2 times it, relative, on the ratio);
- where the ratio's interval reaches below the curve's softest ratio, the
  interval runs down to 0 (nothing softer can be excluded);
- relative: the curve's scale parameter s (its fitted standard error), the
  thickness (its standard uncertainty over T: measured, or the device file's
  nominal one) and, beyond the stiffest or softest calibration sample, the
  distance outside them in ln E (the model is then trusted for no more than
  that; such readings are flagged extrapolated).

The interval is modulus x exp(-/+ z sqrt(sum)), z = ``interval_z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feedback.types import Flag

_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower


@dataclass(frozen=True)
class CurveUncertainty:
    """What a calibration knows about its own error (from the calibration file)."""

    reference_thickness_mm: float = 3.0
    ratio_scatter: float = 0.0  # RMS of the samples' ratio residuals
    s_relative_se: float = 0.0  # standard error of s over s
    calibrated_range_kpa: tuple[float, float] = (0.0, math.inf)  # softest..stiffest sample, at T_ref
    equilibration_sd: float = 0.0  # relative standard error of one film gain


@dataclass(frozen=True)
class ModulusReading:
    """Per-taxel modulus (kPa) and interval, flag, and whether it lies beyond the calibration samples."""

    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray
    extrapolated: np.ndarray


def read_modulus(curve, ratio, ratio_se, *, thickness_mm, thickness_sd_mm,
                 interval_z: float = 1.96) -> ModulusReading:
    """Invert ``curve`` at ``ratio`` (any shape) for tissue ``thickness_mm`` thick (a number or
    one per ratio), with the full interval."""
    thickness_mm = np.asarray(thickness_mm, dtype=float)
    thickness_sd_mm = np.asarray(thickness_sd_mm, dtype=float)
    ref = getattr(curve, "reference_thickness_mm", None)  # a curve without an uncertainty: no scaling
    u = getattr(curve, "uncertainty", None) or CurveUncertainty(
        reference_thickness_mm=thickness_mm if ref is None else float(ref))
    r = np.asarray(ratio, dtype=float)
    se = np.asarray(ratio_se, dtype=float)
    if se.shape != r.shape:
        se = np.broadcast_to(se, r.shape)
    sigma_r = np.sqrt(se**2 + u.ratio_scatter**2 + 2.0 * (r * u.equilibration_sd) ** 2)
    finite = bool(np.isfinite(sigma_r).all())  # then nan_to_num changes nothing
    est = curve.invert(r, interval_z * (sigma_r if finite else np.nan_to_num(sigma_r, nan=0.0)))
    flag = np.asarray(est.flag)
    ok = flag == _OK
    all_ok = bool(ok.all())
    e_ref = np.asarray(est.modulus_kpa, dtype=float)
    soft, stiff = u.calibrated_range_kpa
    with np.errstate(invalid="ignore", divide="ignore"):
        h_lo = np.log(e_ref / np.asarray(est.lo_kpa))
        h_hi = np.log(np.asarray(est.hi_kpa) / e_ref)
        outside = (e_ref > stiff) | (e_ref < soft)
        if outside.any():
            beyond = np.where(e_ref > stiff, np.log(e_ref / stiff),
                              np.where(e_ref < soft, np.log(soft / np.maximum(e_ref, 1e-300)), 0.0))
            extrapolated = ok & (beyond > 0)
            rel = u.s_relative_se**2 + (thickness_sd_mm / thickness_mm) ** 2 + beyond**2
        else:  # beyond is 0 everywhere (and adds nothing)
            extrapolated = np.zeros(r.shape, dtype=bool)
            rel = u.s_relative_se**2 + (thickness_sd_mm / thickness_mm) ** 2
    z2rel = (interval_z**2) * rel
    scale = thickness_mm / u.reference_thickness_mm
    modulus = e_ref * scale
    lo = modulus * np.exp(-np.sqrt(h_lo**2 + z2rel))
    hi = modulus * np.exp(np.sqrt(h_hi**2 + z2rel))
    # where the ratio interval reaches past the curve's softest ratio the reading cannot
    # exclude softer tissue: the interval then runs down to 0
    r_floor = getattr(curve, "ratio_range", (-np.inf, np.inf))[0]
    reach = r - interval_z * (sigma_r if finite else np.nan_to_num(sigma_r, nan=np.inf))
    lo[reach <= r_floor] = 0.0
    if not all_ok:
        bad = ~ok
        for a in (modulus, lo, hi):
            a[bad] = np.nan
    return ModulusReading(modulus, lo, hi, flag.astype(np.int8, copy=False), extrapolated)
