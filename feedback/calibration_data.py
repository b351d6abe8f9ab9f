"""Calibration data files: measured force ratios on samples of known modulus interval.

A data file (``resources/calibration/*.toml``, format in docs/model.md) holds the
sensor's fixed constants, the fit settings and the samples that
``feedback.calibration_fit`` fits the curve to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from devices.toml_schema import FileSchema, Integer, Number, Pair, Table, TableList, Text
from feedback.model import DEFAULT_ELEMENTS_PER_REGION, MAX_ELEMENTS_PER_REGION

DATA_FORMAT = "palpate-calibration-data-1"
# Upper limit of a fit's flexibility bounds: far above any sensor (docs/model.md: this
# one's kappa is below 1), and where the model still solves cleanly at 16+ elements.
MAX_FLEXIBILITY = 1e4
# Plausibility bounds of a data file: beyond them a fit overflows or divides by ~0.
MIN_AREA_RATIO, MAX_AREA_RATIO = 1e-3, 1e3  # A = A_c/A_r; the paper's sensor has 11.6
MAX_MODULUS_KPA = 1e6  # 1 GPa: stiffer than any tissue or rubber sample
MIN_RATIO_SD = 1e-6  # a force ratio is never known better than this


@dataclass(frozen=True)
class CalibrationSample:
    """One calibration measurement: a modulus interval and the force ratio measured on it."""

    sample_id: str
    modulus_lo_kpa: float
    modulus_hi_kpa: float
    force_ratio: float
    provenance: str
    thickness_mm: float | None = None  # the sample's thickness; None: the sensor's tissue_thickness_mm
    recording: Path | None = None  # a recording of the sample, whose ratio calibrate measures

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
    equilibration_recording: Path | None = None  # a uniform-load recording: per-taxel film gains
    # recordings of uniform sheets under the jaw: uniform tissue's pressure pattern (feedback.uniform_pattern)
    contrast_recordings: tuple[Path, ...] = ()

    def sample_thickness_mm(self, sample: CalibrationSample) -> float:
        return self.tissue_thickness_mm if sample.thickness_mm is None else sample.thickness_mm

    @property
    def needs_measuring(self) -> bool:
        return any(s.recording is not None for s in self.samples)


DATA_FILE = FileSchema("calibration data file", {
    "format": Text(choices=(DATA_FORMAT,)),
    "source": Table({"title": Text(), "citation": Text()}),
    "sensor": Table({
        "area_ratio": Number(MIN_AREA_RATIO, MAX_AREA_RATIO),
        "compliant_modulus_kpa": Number(0.0, lo_open=True, unit="kPa"),
        "tissue_thickness_mm": Number(0.0, lo_open=True, unit="mm"),
    }),
    "fit": Table({
        "ratio_sd": Number(MIN_RATIO_SD, 1.0),
        "flexibility_bounds": Pair(0.0, MAX_FLEXIBILITY, increasing=True),
        "ratio_resolution": Number(0.0, 1.0, lo_open=True),
        "elements_per_region": Integer(1, MAX_ELEMENTS_PER_REGION, default=DEFAULT_ELEMENTS_PER_REGION),
    }),
    "sample": TableList(Table({
        "id": Text(),
        "modulus_lo_kpa": Number(0.0, MAX_MODULUS_KPA, lo_open=True, unit="kPa"),
        "modulus_hi_kpa": Number(0.0, MAX_MODULUS_KPA, unit="kPa"),
        "force_ratio": Number(0.0, 1.0, lo_open=True, default=None),
        "recording": Text(default=""),
        "thickness_mm": Number(0.0, 1e3, lo_open=True, unit="mm", default=None),
        "provenance": Text(),
    }), min_count=2),
    "equilibration": Table({"recording": Text(), "provenance": Text()}, default=None),
    "contrast_sheet": TableList(Table({"recording": Text(), "provenance": Text()}), default=()),
})


def load_calibration_data(path) -> CalibrationData:
    """Read and validate a calibration data file (TOML; format in docs/model.md)."""
    path = Path(path)
    doc = DATA_FILE.load(path)
    samples = []
    for t in doc["sample"]:
        lo, hi = t["modulus_lo_kpa"], t["modulus_hi_kpa"]
        if hi < lo:
            t.out_of_range("modulus_hi_kpa", f"must be >= modulus_lo_kpa ({lo:g})", hi)
        ratio, recording = t["force_ratio"], t["recording"]
        if (ratio is None) == (not recording):
            t.malformed("force_ratio", "or recording: give exactly one (a measured ratio, or a recording "
                        "of the sample for 'palpate calibrate' to measure)")
        samples.append(CalibrationSample(
            sample_id=t["id"], modulus_lo_kpa=lo, modulus_hi_kpa=hi,
            force_ratio=float("nan") if ratio is None else ratio, provenance=t["provenance"],
            thickness_mm=t["thickness_mm"],
            recording=(path.parent / recording) if recording else None))
    eq = doc["equilibration"]
    sensor, fit = doc["sensor"], doc["fit"]
    return CalibrationData(
        path=path,
        title=doc["source"]["title"],
        source=doc["source"]["citation"],
        area_ratio=sensor["area_ratio"],
        compliant_modulus_kpa=sensor["compliant_modulus_kpa"],
        tissue_thickness_mm=sensor["tissue_thickness_mm"],
        ratio_sd=fit["ratio_sd"],
        flexibility_bounds=fit["flexibility_bounds"],
        ratio_resolution=fit["ratio_resolution"],
        elements_per_region=fit["elements_per_region"],
        samples=tuple(samples),
        equilibration_recording=(path.parent / eq["recording"]) if eq else None,
        contrast_recordings=tuple(path.parent / t["recording"] for t in doc["contrast_sheet"]),
    )
