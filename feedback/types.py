"""Results the feedback pipeline hands to the view, the recorder and the CLI.

The view reads a ``TactileMap``; it never computes. Arrays are ``(rows, cols)``,
read-only, with NaN where a value does not exist (no reading, out of range).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from devices.types import DeviceInfo, SourceState


class Flag(enum.IntEnum):
    """Why a taxel has no in-range modulus. OK means it has one."""

    OK = 0
    NO_READING = 1
    SOFTER_THAN_MEASURABLE = 2
    STIFFER_THAN_MEASURABLE = 3
    LIGHT_LOAD = 4  # touching: the tissue loads the taxel, too little to read (no reading otherwise)
    FORCE_ONLY = 5  # a force-only sensor (one film per taxel): it measures force, never a stiffness
    SENSOR_FAULT = 6  # the taxel's film is dead, stuck, intermittent, noisy or its gain moved (feedback/health.py)

    @property
    def text(self) -> str:
        return FLAG_TEXT[self]


FLAG_TEXT = {
    Flag.OK: "",
    Flag.NO_READING: "no reading",
    Flag.SOFTER_THAN_MEASURABLE: "softer than measurable",
    Flag.STIFFER_THAN_MEASURABLE: "stiffer than measurable",
    Flag.LIGHT_LOAD: "in contact, too little load to read",
    Flag.FORCE_ONLY: "force only: this sensor measures no stiffness",
    Flag.SENSOR_FAULT: "sensor fault",
}
FORCE_ONLY_TEXT = "this sensor measures force only (one film per taxel): no stiffness, no modulus"

NO_CLASS = -1  # class_index of a taxel whose flag is not OK


class AlertState(enum.StrEnum):
    """The two edges of an alert: raised, or cleared."""

    RAISED = "raised"
    CLEARED = "cleared"


@dataclass(frozen=True)
class AlertLocation:
    """Where an alert places what it found (a buried lump's centre): ``row``, ``col`` in taxel units from
    the first taxel's centre (may lie off the face), the same in mm along and across the jaw, its 1-sigma
    radius ``sd_mm``, the face edge it lies beyond (``"row 15"``, ``"row 0 and col 7"``; None on the face),
    and whether the peak's fit failed and the centre is the marked taxels' centroid."""

    row: float
    col: float
    along_mm: float
    across_mm: float
    sd_mm: float
    beyond_edge: str | None = None
    centroid_fallback: bool = False

    def as_dict(self) -> dict:
        return {"row": round(self.row, 3), "col": round(self.col, 3), "along_mm": round(self.along_mm, 3),
                "across_mm": round(self.across_mm, 3), "sd_mm": round(self.sd_mm, 3),
                "beyond_edge": self.beyond_edge, "centroid_fallback": bool(self.centroid_fallback)}


@dataclass(frozen=True)
class Alert:
    """An alert that is active now (state raised), or an edge (raised / cleared) in an event log.

    ``kind`` is the name of a registered alert kind (``feedback.alerts.alert_kind``);
    ``t_s`` is seconds from the stream's (or the recording's) first frame, the one
    clock people read; ``device_time_s`` is the device's own clock at the same
    moment. ``value`` is the number that triggered the edge (newtons, a contrast,
    beats per minute: the kind's ``value_unit``), NaN when there is none; the
    message says the same number. ``location`` is where the alert places what it
    found (a buried lump's raised edge), None for the others; the message says it too.
    """

    kind: str
    state: AlertState
    t_s: float
    message: str
    taxels: tuple[tuple[int, int], ...] = ()
    value: float = float("nan")
    device_time_s: float = float("nan")
    location: AlertLocation | None = None

    @property
    def active(self) -> bool:
        return self.state is AlertState.RAISED

    def as_dict(self) -> dict:
        """JSON-ready (NaN as None): the alert record of ``analyze --json`` and of log events."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"kind": self.kind, "state": self.state.value, "t_s": num(self.t_s),
                "device_time_s": num(self.device_time_s), "message": self.message,
                "taxels": [[int(r), int(c)] for r, c in self.taxels], "value": num(self.value),
                "location": None if self.location is None else self.location.as_dict()}

    def event_data(self) -> dict:
        """The fields of its log event (kind ``"alert"``, text the message): docs/recording.md."""
        d = self.as_dict()
        d["alert"] = d.pop("kind")
        del d["message"]
        return d


@dataclass(frozen=True)
class Cue:
    """A one-shot audio cue: the ``sound`` of an alert kind, decided at ``t_s``."""

    sound: str
    t_s: float


@dataclass(frozen=True)
class Tone:
    """The continuous stiffness sonification: silent when ``gain == 0``."""

    pitch_hz: float = 0.0
    gain: float = 0.0


@dataclass(frozen=True)
class TactileMap:
    """The pipeline's answer for the newest window.

    ``t_s`` is the time of the window's newest frame in seconds from the stream's
    first frame (``device_time_s`` the same moment on the device's clock).
    ``live`` is False when the source is stalled or disconnected (or nothing has
    arrived yet): the view must then show "no data", never the arrays.
    Forces are quasi-static newtons per taxel (mean over the newest hop);
    ``amplitude_n`` is the RMS dynamic total force over the window;
    ``tooth_protrusion`` is 0..1 (1 = the rigid part stands out most).
    """

    info: DeviceInfo
    t_s: float
    live: bool
    source_state: SourceState
    rigid_force_n: np.ndarray
    total_force_n: np.ndarray
    grasp_force_n: float
    force_ratio: np.ndarray
    force_ratio_se: np.ndarray
    modulus_kpa: np.ndarray
    modulus_lo_kpa: np.ndarray
    modulus_hi_kpa: np.ndarray
    class_index: np.ndarray
    flag: np.ndarray
    contact: np.ndarray
    quality_r2: np.ndarray
    amplitude_n: np.ndarray
    tooth_protrusion: np.ndarray
    alerts: tuple[Alert, ...] = ()
    cues: tuple[Cue, ...] = ()
    tone: Tone = field(default_factory=Tone)
    # Added by the pipeline (issue 4): taxels with a saturated or non-finite
    # sample in the window or since the last tare; the alert edges (raised /
    # cleared) of this hop; the hop's running number since the last reset.
    invalid: np.ndarray | None = None
    edges: tuple[Alert, ...] = ()
    hop_index: int = 0
    device_time_s: float = float("nan")
    # Added by issue 13: readings beyond the calibration's samples (interval widened),
    # and the thickness the moduli were inverted with (feedback.thickness.Thickness).
    extrapolated: np.ndarray | None = None
    thickness: object = None
    # Held readings on a static grasp (feedback/map_readings.py): the taxel shows its last reading
    # while contact persists without a new one; its age in s (NaN where not held).
    held: np.ndarray | None = None
    held_age_s: np.ndarray | None = None
    # Readings at a contrast edge (feedback/map_readings.py): the taxel's footprint may span both
    # sides, so its reading is apparent, and its interval spans its neighbours' readings.
    apparent: np.ndarray | None = None
    # The pressure contrast (feedback/pressure_contrast.py): each taxel's total force over what uniform
    # tissue would give at that place in that grasp (1: as uniform tissue; above: something stiffer
    # under it, at or below the surface), and its standard error relative to it (a log's); NaN where
    # too little of the face is in contact to fit the reference.
    pressure_contrast: np.ndarray | None = None
    pressure_contrast_se: np.ndarray | None = None
    # Sensor health (feedback/health.py): each taxel's fault (a TaxelFault code, 0 none; a taxel at fault
    # is masked: Flag.SENSOR_FAULT, no force, modulus or class), a bit per film at fault, and each film's
    # offset tracked out of contact (films, rows, cols) counts.
    sensor_fault: np.ndarray | None = None
    sensor_fault_films: np.ndarray | None = None
    offset_counts: np.ndarray | None = None
    # Drift compensation (feedback/health_drift.py): the offset subtracted from each film's counts before
    # its force was reconstructed (films, rows, cols) counts; 0 until a drift is established.
    drift_offset_counts: np.ndarray | None = None

    @classmethod
    def of_fields(cls, fields: dict) -> TactileMap:
        """The map of ``fields``, a dict of every field by name: ``TactileMap(**fields)`` without the generated
        ``__init__``, which costs more than the rest of a hop's map (the pipeline makes 40 a second this way)."""
        m = object.__new__(cls)
        m.__dict__.update(fields)
        return m

    @property
    def force_only(self) -> bool:
        """The map of a force-only sensor: forces, contact and alerts, never a modulus."""
        return self.info.force_only

    @property
    def pressure_kpa(self) -> np.ndarray:
        """Each taxel's quasi-static force over its area (pitch squared), kPa; NaN where no force is known."""
        return np.maximum(np.asarray(self.total_force_n, float), 0.0) / (self.info.pitch_mm ** 2) * 1e3

    @property
    def contact_area_mm2(self) -> float:
        """The area of the taxels in contact, mm^2 (NaN when the map has no data)."""
        if not self.live:
            return float("nan")
        return float(np.count_nonzero(self.contact)) * self.info.pitch_mm ** 2

    @property
    def centre_of_pressure_mm(self) -> tuple[float, float]:
        """The force-weighted centre of the taxels in contact, (along, across) the jaw in mm from the
        first taxel's centre; NaN when nothing is in contact."""
        force = np.where(np.asarray(self.contact, bool), np.maximum(np.nan_to_num(self.total_force_n), 0.0), 0.0)
        total = float(force.sum())
        if not self.live or total <= 0:
            return (float("nan"), float("nan"))
        rows, cols = np.indices(force.shape)
        pitch = self.info.pitch_mm
        return (float((force * rows).sum() / total) * pitch, float((force * cols).sum() / total) * pitch)

    @property
    def peak(self) -> tuple[float, tuple[int, int] | None]:
        """The largest taxel force (N) and its taxel (row, col); (NaN, None) when the map has no data."""
        force = np.asarray(self.total_force_n, float)
        if not self.live or not np.isfinite(force).any():
            return float("nan"), None
        i = int(np.nanargmax(force))
        r, c = divmod(i, force.shape[1])
        return float(force[r, c]), (r, c)

    def modulus_or_bound_kpa(self) -> np.ndarray:
        """Modulus (kPa) where in range, -inf softer than measurable, +inf stiffer, NaN no reading.

        One number per taxel that still orders correctly (a median over windows
        means what ``palpate analyze`` reports); what the LSL map stream carries.
        """
        flag = np.asarray(self.flag)
        value = np.where(flag == Flag.OK, self.modulus_kpa, np.nan)
        value = np.where(flag == Flag.SOFTER_THAN_MEASURABLE, -np.inf, value)
        return np.where(flag == Flag.STIFFER_THAN_MEASURABLE, np.inf, value)
