"""Pipeline settings and what the pipeline needs of a curve and of softness classes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from devices.errors import InvalidValueError
from feedback.alerts import AlertSettings
from feedback.cues import CueSettings
from feedback.equilibration import Equilibration
from feedback.health import HealthSettings
from feedback.reading import CurveUncertainty
from feedback.thickness_law import ThicknessLaw
from feedback.uniform_pattern import UniformPattern


class ModulusEstimateLike(Protocol):
    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray


class CurveLike(Protocol):
    """What the pipeline needs of ``feedback.calibrated_curve.CalibratedCurve``: the table, and what
    the calibration knows of its error, the device's films, the thickness and the face's uniform pattern
    (built with it)."""

    flexibility: float  # the sensor model's, for the tooth protrusion (0: a rigid indenter)
    modulus_range_kpa: tuple[float, float]  # what it measures: out-of-range readings count at its edges
    ratio_range: tuple[float, float]
    uncertainty: CurveUncertainty
    equilibration: Equilibration | None
    thickness_law: ThicknessLaw
    contrast_pattern: UniformPattern | None  # uniform tissue's pressure pattern on the face (or None)

    def force_ratio(self, modulus_kpa): ...

    def invert(self, ratio, ratio_se=None) -> ModulusEstimateLike: ...

    def with_equilibration(self, equilibration: Equilibration | None) -> CurveLike: ...


class ClassesLike(Protocol):
    """What the pipeline needs of ``feedback.classes.SoftnessClasses``."""

    names: tuple[str, ...]
    hardest: int

    def classify(self, modulus_kpa, flag, previous=None) -> np.ndarray: ...

    def classify_hops(self, modulus_kpa, flag, previous=None) -> np.ndarray:
        """``classify`` of k consecutive hops ``(k, ...)``, each held against the one before."""


@dataclass(frozen=True)
class PipelineSettings:
    """Window, gate, contact and drift-control settings (forces in N per taxel unless said)."""

    window_s: float = 0.5
    hop_s: float = 0.025
    min_amplitude_n: float = 0.003
    min_r2: float = 0.8
    interval_coverage: float = 0.95  # a reading's interval: this probability of holding the truth
    contact_on_n: float = 0.02
    contact_off_n: float = 0.01
    # a taxel with no reading that carries at least this quasi-static force and dynamic amplitude
    # (about 30 and 7 times the films' noise) is "in contact, too little load to read", not untouched
    light_contact_n: float = 0.005
    light_amplitude_n: float = 0.001
    leak_s: float = 10.0
    auto_tare_s: float = 2.0
    offset_settle_tau: float = 4.0
    quiet_amplitude_n: float = 0.002
    # the window restarts where a taxel's ratio changed (feedback.adaptive_window); change_z = 0: never
    change_z: float = 5.0
    change_rel: float = 0.3
    min_window_s: float = 0.1
    alerts: AlertSettings = field(default_factory=AlertSettings)
    cues: CueSettings = field(default_factory=CueSettings)
    health: HealthSettings = field(default_factory=HealthSettings)

    def __post_init__(self) -> None:
        for name in ("window_s", "hop_s", "min_amplitude_n", "contact_on_n", "contact_off_n",
                     "light_contact_n", "light_amplitude_n",
                     "leak_s", "auto_tare_s", "quiet_amplitude_n", "offset_settle_tau"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and v > 0):
                raise InvalidValueError(f"pipeline setting {name} must be positive, got {v!r}")
        if not (isinstance(self.interval_coverage, float) and 0.5 <= self.interval_coverage < 1):
            raise InvalidValueError("pipeline setting interval_coverage must be in [0.5, 1), got "
                                    f"{self.interval_coverage!r}")
        if not 0.0 <= self.min_r2 < 1.0:
            raise InvalidValueError(f"pipeline setting min_r2 must be in [0, 1), got {self.min_r2!r}")
        if self.contact_off_n > self.contact_on_n:
            raise InvalidValueError("pipeline setting contact_off_n must not exceed contact_on_n")
        if self.window_s < self.hop_s:
            raise InvalidValueError("pipeline setting window_s must be at least hop_s")
        for name in ("change_z", "change_rel"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < 100):
                raise InvalidValueError(f"pipeline setting {name} must be in [0, 100), got {v!r}")
        if not (isinstance(self.min_window_s, int | float) and 0 < self.min_window_s <= self.window_s):
            raise InvalidValueError(f"pipeline setting min_window_s must be in (0, window_s], got "
                                    f"{self.min_window_s!r}")

    def min_window_hops(self, sample_rate_hz: float) -> int:
        """Hops a window restarted at a change must hold before it gives a reading (at least 1)."""
        hop, hops = self.frames(sample_rate_hz)
        return max(1, min(hops, int(round(self.min_window_s * sample_rate_hz / hop))))

    def frames(self, sample_rate_hz: float) -> tuple[int, int]:
        """(hop_frames, window_hops) at a sample rate; the window is a whole number of hops."""
        hop = max(1, int(round(self.hop_s * sample_rate_hz)))
        hops = max(1, int(round(self.window_s * sample_rate_hz / hop)))
        return hop, hops

