"""Calibration files: the fitted force-ratio curve as a TOML file, written and loaded.

The curve is the 2D model with lam proportional to the tissue modulus,
FR(E_s) = model(lam = s*E_s, A, kappa), at a reference thickness; s and the
flexibility kappa (bounded) are fitted to calibration measurements, and with
samples of several thicknesses the thickness law's sensing depth too
(``feedback.calibration_data``, ``feedback.calibration_fit``,
``feedback.thickness_law``; docs/model.md).

A calibration file records the fitted parameters and everything needed to judge
them (uncertainties, residual per sample, RMS, data source, model version, date)
plus the measurable modulus range. ``load_calibration`` validates it and builds a
``feedback.calibrated_curve.CalibratedCurve``.
"""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path

import numpy as np
import tomli_w

from devices.errors import InvalidValueError
from devices.toml_schema import (
    Boolean,
    FileSchema,
    Integer,
    Number,
    NumberGrid,
    NumberList,
    Pair,
    Table,
    TableList,
    Text,
)
from feedback.calibrated_curve import CalibratedCurve
from feedback.calibration_data import MAX_AREA_RATIO, MIN_AREA_RATIO, load_calibration_data
from feedback.calibration_fit import CalibrationFit, fit_calibration
from feedback.equilibration import Equilibration
from feedback.model import MAX_ELEMENTS_PER_REGION, MODEL_VERSION
from feedback.reading import CurveUncertainty
from feedback.thickness_law import LAW_KINDS, ThicknessLaw
from feedback.types import Flag
from feedback.uniform_pattern import MIN_SHEETS, UniformPattern
from resources import resource_path

__all__ = ["fit_calibration", "load_calibration", "load_calibration_data", "write_calibration"]

CALIBRATION_FORMAT = "palpate-calibration-2"
OLDER_FORMATS = ("palpate-calibration-1",)  # no thickness law (the paper's, assumed), scatter not per dof


def default_calibration_path() -> Path:
    return resource_path("calibration", "default.toml")



def calibration_document(fit: CalibrationFit, created: _dt.datetime | None = None,
                         equilibration: Equilibration | None = None,
                         contrast_pattern: UniformPattern | None = None, device_id: str = "") -> dict:
    """The calibration file's content as a TOML-ready dict; ``device_id`` the device instance it was made
    for ("": not known, e.g. a paper's table; the equilibration's device when there is one)."""
    created = created or _dt.datetime.now(_dt.UTC).replace(microsecond=0)
    d = fit.data
    device_id = device_id or (equilibration.device_id if equilibration is not None else "")
    doc = {
        "format": CALIBRATION_FORMAT,
        "model_version": MODEL_VERSION,
        "created": created.isoformat(),
        **({"device_id": device_id} if device_id else {}),
        "data_source": f"{d.path.name}: {d.title}",
        "data_citation": d.source,
        "curve": {
            "area_ratio": d.area_ratio,
            "s_per_kpa": fit.s_per_kpa,
            "flexibility": fit.flexibility,
            "elements_per_region": d.elements_per_region,
            "compliant_modulus_kpa": d.compliant_modulus_kpa,
            "tissue_thickness_mm": d.tissue_thickness_mm,
        },
        "thickness": _law_table(fit.thickness_law),
        "range": {
            "modulus_kpa": list(fit.modulus_range_kpa),
            "ratio": list(fit.curve.ratio_range),
            "ratio_resolution": d.ratio_resolution,
            # softest and stiffest sample (mid-interval) at the reference thickness, through the
            # thickness law: beyond them a reading is extrapolated (feedback/reading.py)
            "calibrated_modulus_kpa": list(fit.curve.uncertainty.calibrated_range_kpa),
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
            "ratio_scatter": fit.ratio_scatter,
        },
        "residual": [
            {
                "id": r.sample.sample_id,
                "modulus_lo_kpa": r.sample.modulus_lo_kpa,
                "modulus_hi_kpa": r.sample.modulus_hi_kpa,
                "thickness_mm": d.sample_thickness_mm(r.sample),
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
    if equilibration is not None:
        eq = equilibration
        doc["equilibration"] = {
            "source": eq.source,
            "device_id": eq.device_id,
            "gain_sd": eq.gain_sd,
            "rigid_gain": eq.rigid_gain.tolist(),
            "total_gain": eq.total_gain.tolist(),
        }
        if eq.rigid_tau_s is not None:
            doc["equilibration"].update(tau_sd=eq.tau_sd, rigid_tau_s=eq.rigid_tau_s.tolist(),
                                        total_tau_s=eq.total_tau_s.tolist())
    if contrast_pattern is not None:
        pat = contrast_pattern
        doc["contrast"] = {"source": pat.source, "sheets": pat.sheets, "pitch_mm": pat.pitch_mm,
                           "plane": list(pat.plane), "thickness_mm": pat.thickness_mm.tolist(),
                           "modulus_kpa": pat.modulus_kpa.tolist(), "weights": pat.weights.tolist(),
                           "misfit": pat.misfit.tolist(),
                           "component": [{"log_force": c.tolist()} for c in pat.components]}
        if pat.hinge_mm is not None:
            doc["contrast"]["hinge_mm"] = pat.hinge_mm
    return doc


def _law_table(law: ThicknessLaw) -> dict:
    table = {"law": law.kind, "summary": law.describe()}
    if law.kind != "assumed":
        table.update(sensing_depth_mm=law.sensing_depth_mm, ln_depth_se=law.ln_depth_se,
                     calibrated_thickness_mm=list(law.calibrated_thickness_mm))
    return table


def write_calibration(fit: CalibrationFit, path, created: _dt.datetime | None = None,
                      equilibration: Equilibration | None = None,
                      contrast_pattern: UniformPattern | None = None, device_id: str = "") -> Path:
    """Write a calibration file (TOML) and check that it loads back."""
    from devices.outpath import atomic_output

    path = Path(path)
    text = tomli_w.dumps(calibration_document(fit, created, equilibration, contrast_pattern, device_id))
    with atomic_output(path, overwrite=True) as tmp:  # the old file stays until the new one loads
        tmp.write_text(text, encoding="utf-8")
        load_calibration(tmp)
    return path


_POSITIVE_MM = Number(0.0, lo_open=True, unit="mm")
CALIBRATION_FILE = FileSchema("calibration file", {
    "format": Text(choices=(CALIBRATION_FORMAT, *OLDER_FORMATS)),
    "model_version": Text(),
    "created": Text(),
    # the device instance it was made for (its DeviceInfo.device_id); files written before it was
    # recorded have none, and a source opened with them cannot be checked (feedback/calibration_check.py)
    "device_id": Text(default=""),
    "data_source": Text(),
    "data_citation": Text(),
    "curve": Table({
        "area_ratio": Number(MIN_AREA_RATIO, MAX_AREA_RATIO),
        "s_per_kpa": Number(0.0, lo_open=True, unit="1/kPa"),
        "flexibility": Number(0.0),
        "elements_per_region": Integer(1, MAX_ELEMENTS_PER_REGION),
        "compliant_modulus_kpa": Number(0.0, lo_open=True, unit="kPa"),
        "tissue_thickness_mm": _POSITIVE_MM,
        "implied_compliant_thickness_mm": Number(0.0, lo_open=True, unit="mm", default=None),  # format 1
    }),
    "thickness": Table({
        "law": Text(choices=LAW_KINDS),
        "summary": Text(default=""),
        "sensing_depth_mm": Number(0.0, 1e6, lo_open=True, unit="mm", default=None),
        "ln_depth_se": Number(0.0, 100.0, default=0.0),
        "calibrated_thickness_mm": Pair(0.0, 1e3, lo_open=True, unit="mm", default=None),
    }, default=None),
    "range": Table({
        "modulus_kpa": Pair(0.0, lo_open=True, unit="kPa", increasing=True),
        "ratio": Pair(0.0, 1.0, increasing=True),
        "ratio_resolution": Number(0.0, 1.0, lo_open=True),
        "calibrated_modulus_kpa": Pair(0.0, lo_open=True, unit="kPa", default=None),
    }),
    "fit": Table({
        "method": Text(),
        "ratio_sd": Number(0.0, lo_open=True),
        "flexibility_bounds": Pair(0.0, increasing=True),
        "s_per_kpa_se": Number(0.0),
        "flexibility_se": Number(0.0, nan_ok=True),
        "correlation": Number(-1.0, 1.0, nan_ok=True),
        "flexibility_at_bound": Boolean(),
        "chi2": Number(0.0),
        "dof": Integer(1),
        "rms_ratio_error": Number(0.0),
        "ratio_scatter": Number(0.0, default=None),
    }),
    "residual": TableList(Table({
        "id": Text(),
        "flag": Text(choices=tuple(f.name for f in Flag)),
        "within_interval": Boolean(),
        "modulus_lo_kpa": Number(0.0, unit="kPa"),
        "modulus_hi_kpa": Number(0.0, unit="kPa"),
        "thickness_mm": Number(0.0, lo_open=True, unit="mm", default=None),
        "measured_ratio": Number(0.0),
        "fitted_ratio": Number(0.0),
        "sd": Number(0.0),
        "residual": Number(-1.0, 1.0),
        "predicted_modulus_kpa": Number(0.0, unit="kPa", nan_ok=True),
    })),
    "equilibration": Table({
        "source": Text(),
        "device_id": Text(default=""),  # the device instance it was measured on ("": any of this shape)
        "gain_sd": Number(0.0, 1.0),
        "rigid_gain": NumberGrid(0.2, 5.0),
        "total_gain": NumberGrid(0.2, 5.0),
        "tau_sd": Number(0.0, 1.0, default=0.0),
        "rigid_tau_s": NumberGrid(0.0, 1e6, lo_open=True, unit="s", default=None),
        "total_tau_s": NumberGrid(0.0, 1e6, lo_open=True, unit="s", default=None),
    }, default=None),
    # uniform tissue's pressure pattern on the face (feedback.uniform_pattern), from [[contrast_sheet]] recordings
    "contrast": Table({
        "source": Text(),
        "sheets": Integer(MIN_SHEETS),
        "pitch_mm": Number(0.0, 1e3, lo_open=True, unit="mm"),
        "hinge_mm": Number(0.0, 1e6, lo_open=True, unit="mm", default=None),
        "plane": Pair(-10.0, 10.0),
        "thickness_mm": NumberList(0.0, 1e3, lo_open=True, unit="mm", min_len=MIN_SHEETS, max_len=1000),
        "modulus_kpa": NumberList(0.0, 1e6, lo_open=True, unit="kPa", min_len=MIN_SHEETS, max_len=1000),
        "weights": NumberGrid(-100.0, 100.0),
        "misfit": NumberGrid(0.0, 1.0, lo_open=True),
        "component": TableList(Table({"log_force": NumberGrid(-1.0, 1.0)}), min_count=1),
    }, default=None),
})


def _load_law(doc, reference_mm: float) -> ThicknessLaw:
    table = doc["thickness"]
    if table is None or table["law"] == "assumed":
        return ThicknessLaw.paper(reference_mm)
    for key in ("sensing_depth_mm", "calibrated_thickness_mm"):
        if table[key] is None:
            table.malformed(key, f"is needed by a {table['law']!r} thickness law")
    return ThicknessLaw(table["law"], reference_mm, table["sensing_depth_mm"], table["ln_depth_se"],
                        tuple(table["calibrated_thickness_mm"]))


def load_calibration(path=None) -> CalibratedCurve:
    """Read and validate a calibration file (None = the shipped default) and build its curve."""
    path = default_calibration_path() if path is None else Path(path)
    doc = CALIBRATION_FILE.load(path)
    if doc["model_version"] != MODEL_VERSION:
        doc.malformed("model_version", f"is {doc['model_version']!r} but this Palpate's model is "
                      f"{MODEL_VERSION!r}; recalibrate with 'palpate calibrate'")
    try:
        _dt.datetime.fromisoformat(doc["created"])
    except ValueError:
        doc.malformed("created", "must be an ISO 8601 date-time", doc["created"])
    curve, rng, fit = doc["curve"], doc["range"], doc["fit"]
    calibrated = rng["calibrated_modulus_kpa"]
    eq = doc["equilibration"]
    equilibration = None
    if eq is not None:
        try:
            equilibration = Equilibration(eq["rigid_gain"], eq["total_gain"], eq["gain_sd"], eq["source"],
                                          eq["device_id"], eq["rigid_tau_s"], eq["total_tau_s"], eq["tau_sd"])
        except InvalidValueError as exc:
            doc.malformed("equilibration", str(exc))
    contrast = doc["contrast"]
    pattern = None
    if contrast is not None:
        try:
            if contrast["sheets"] != len(contrast["thickness_mm"]):
                raise InvalidValueError(f"sheets is {contrast['sheets']} but it lists "
                                        f"{len(contrast['thickness_mm'])} thicknesses")
            pattern = UniformPattern(np.stack([c["log_force"] for c in contrast["component"]]),
                                     np.atleast_2d(contrast["weights"]), contrast["thickness_mm"],
                                     contrast["modulus_kpa"], contrast["misfit"], contrast["pitch_mm"],
                                     contrast["hinge_mm"], contrast["source"], tuple(contrast["plane"]))
        except (InvalidValueError, ValueError) as exc:
            doc.malformed("contrast", str(exc))
    scatter = fit["ratio_scatter"]
    if scatter is None:  # an older file: its RMS over all samples, corrected to the fit's degrees of freedom
        n = len(doc["residual"])
        scatter = fit["rms_ratio_error"] * math.sqrt(n / fit["dof"]) if n > fit["dof"] else fit["rms_ratio_error"]
    uncertainty = CurveUncertainty(
        ratio_scatter=scatter,
        s_relative_se=fit["s_per_kpa_se"] / curve["s_per_kpa"],
        calibrated_range_kpa=tuple(calibrated) if calibrated is not None else tuple(rng["modulus_kpa"]),
        equilibration_sd=0.0 if eq is None else eq["gain_sd"],
        dof=fit["dof"])
    built = CalibratedCurve(area_ratio=curve["area_ratio"], s_per_kpa=curve["s_per_kpa"],
                            flexibility=curve["flexibility"], modulus_range_kpa=rng["modulus_kpa"],
                            elements_per_region=curve["elements_per_region"], source=doc["data_source"],
                            uncertainty=uncertainty, equilibration=equilibration,
                            thickness_law=_load_law(doc, curve["tissue_thickness_mm"]), contrast_pattern=pattern)
    # The recorded ratio range must be what this model gives for these parameters.
    got = built.ratio_range
    r_lo, r_hi = rng["ratio"]
    if not (math.isclose(got[0], r_lo, abs_tol=1e-6) and math.isclose(got[1], r_hi, abs_tol=1e-6)):
        rng.out_of_range("ratio", f"is {[r_lo, r_hi]!r} but the curve gives [{got[0]:.6g}, {got[1]:.6g}] "
                         "for these parameters; recalibrate with 'palpate calibrate'")
    return built
