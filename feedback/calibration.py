"""Calibration files: the fitted force-ratio curve as a TOML file, written and loaded.

The curve is the 2D model with lam proportional to the tissue modulus,
FR(E_s) = model(lam = s*E_s, A, kappa), s = T_c/(E_c*T_s). The paper does not
give T_c, so s (and the flexibility kappa, bounded) are fitted to calibration
measurements (``feedback.calibration_data``, ``feedback.calibration_fit``;
docs/model.md).

A calibration file records the fitted parameters and everything needed to judge
them (uncertainties, residual per sample, RMS, data source, model version, date)
plus the measurable modulus range. ``load_calibration`` validates it and builds a
``feedback.calibrated_curve.CalibratedCurve``.
"""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path

from devices.errors import FileFormatError
from devices.tomlfile import TomlTable, read_toml
from feedback.calibrated_curve import CalibratedCurve
from feedback.calibration_data import MAX_AREA_RATIO, MIN_AREA_RATIO, load_calibration_data
from feedback.calibration_fit import CalibrationFit, fit_calibration
from feedback.model import MAX_ELEMENTS_PER_REGION, MODEL_VERSION
from feedback.types import Flag

__all__ = ["fit_calibration", "load_calibration", "load_calibration_data", "write_calibration"]

CALIBRATION_FORMAT = "palpate-calibration-1"


def default_calibration_path() -> Path:
    from resources import resource_path

    return resource_path("calibration", "default.toml")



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
    root = TomlTable(read_toml(path), path)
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
