"""Calibration data files: measured force ratios on samples of known modulus interval.

A data file (``resources/calibration/*.toml``, format in docs/model.md) holds the
sensor's fixed constants, the fit settings and the samples that
``feedback.calibration_fit`` fits the curve to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from devices.errors import FileFormatError
from devices.tomlfile import TomlTable, read_toml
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
    root = TomlTable(read_toml(path), path)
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

