"""Device files: what an array is, how its film voltages become newtons, and how its board sends frames.

A device file (TOML, ``resources/devices/*.toml``) gives the array's shape, films
per taxel (2, the paper's sensor; 1, a force-only sensor such as a pressure
array), rate, ADC scale, taxel pitch, each film's sensitivity (mV/N, one number
or one per taxel), the amplifier (a charge amplifier's high-pass time constant,
or ``coupling = "dc"`` for a sensor that reports force directly), the sensor's
area ratio, and in ``[wire]`` how its board sends frames (``devices.decoders``:
protocol v1 by default, text lines or binary frames). The pipeline converts
counts to newtons with it; the simulator runs the same numbers forward. See
docs/pipeline.md for where the defaults come from and docs/protocol.md for
``[wire]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.decoders import WIRE_SECTION, default_wire, wire_for
from devices.errors import InvalidValueError
from devices.toml_schema import (
    FileSchema,
    Integer,
    Number,
    NumberGrid,
    NumberList,
    Section,
    Table,
    Text,
)
from devices.tomlfile import read_toml
from devices.types import DeviceInfo, FrameBlock
from resources import resource_path

SCHEMA = "palpate-device-1"
DEFAULT_DEVICE = resource_path("devices", "default.toml")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class DeviceConfig:
    """A validated device file. Sensitivity arrays are ``(rows, cols)`` mV/N, read-only.

    A force-only device (``info.films == 1``) has its one film's sensitivity as
    ``total_mv_per_n`` (it carries a taxel's whole force) and no ``rigid_mv_per_n``
    (None). ``tau_s`` is infinite for a DC-coupled sensor (no high-pass to invert).
    ``wire`` is how the board sends frames (``devices.decoders``; protocol v1 by default).
    """

    info: DeviceInfo
    rigid_mv_per_n: np.ndarray | None
    total_mv_per_n: np.ndarray
    tau_s: float
    area_ratio: float
    source: str = ""
    # The face's compliant layer and the tissue the device expects (docs/pipeline.md, "Device file").
    compliant_modulus_kpa: float = 24.0
    compliant_thickness_mm: float = 2.6
    nominal_thickness_mm: float = 3.0
    thickness_sd_mm: float = 1.0
    # The jaw: its gap encoder's standard uncertainty, and the hinge's distance behind the face's
    # centre along the jaw (None: the jaws close parallel)
    gap_sd_mm: float = 0.05
    hinge_mm: float | None = None
    # Each film's own amplifier time constant ``(rows, cols, 2)`` s, from an equilibration
    # (feedback/equilibration.py); None: every film has the file's tau_s.
    film_tau_s: np.ndarray | None = None
    wire: object = None
    # each film's amplifier and ADC noise, counts rms (rigid, total): what sets the smallest pressure
    # contrast the total film resolves (docs/pipeline.md, "Pressure contrast")
    noise_counts_rms: tuple[float, float] = (1.0, 1.0)
    # how old a calibration may be before opening this device warns (days; None: its age is not checked)
    calibration_max_age_days: float | None = None

    def __post_init__(self) -> None:
        shape = (self.info.rows, self.info.cols)
        if self.wire is None:
            object.__setattr__(self, "wire", default_wire(self.info))
        if (self.rigid_mv_per_n is None) != self.info.force_only:
            raise InvalidValueError("rigid_mv_per_n is the rigid-element film's: a device with two films needs it, "
                                    "a force-only device (one film) has none")
        for name in ("rigid_mv_per_n", "total_mv_per_n") if not self.info.force_only else ("total_mv_per_n",):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim == 0:
                arr = np.full(shape, float(arr))
            if arr.shape != shape:
                raise InvalidValueError(f"{name} has shape {arr.shape}, the device is {shape[0]}x{shape[1]}")
            if not (np.isfinite(arr).all() and (arr > 0).all()):
                raise InvalidValueError(f"{name} must be positive and finite (mV/N) on every taxel")
            object.__setattr__(self, name, _readonly(arr))
        if not (isinstance(self.tau_s, int | float) and self.tau_s > 0 and not math.isnan(self.tau_s)):
            raise InvalidValueError(f"tau_s must be positive (infinite: DC coupled), got {self.tau_s!r}")
        for name in ("area_ratio", "compliant_modulus_kpa", "compliant_thickness_mm", "nominal_thickness_mm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidValueError(f"{name} must be positive and finite, got {v!r}")
        if self.film_tau_s is not None:
            tau = np.asarray(self.film_tau_s, dtype=np.float64)
            films = self.info.films
            if tau.shape != (*shape, films) or not (np.isfinite(tau).all() and (tau > 0).all()):
                raise InvalidValueError(f"film_tau_s must be {shape[0]}x{shape[1]}x{films} positive time constants")
            object.__setattr__(self, "film_tau_s", _readonly(tau))

    @property
    def rows(self) -> int:
        return self.info.rows

    @property
    def cols(self) -> int:
        return self.info.cols

    @property
    def sample_rate_hz(self) -> float:
        return self.info.sample_rate_hz

    @property
    def force_only(self) -> bool:
        """One film per taxel: the device measures force, not stiffness."""
        return self.info.force_only

    @property
    def dc_coupled(self) -> bool:
        return math.isinf(self.tau_s)

    @property
    def tau_per_film_s(self) -> np.ndarray:
        """``(rows, cols, films)`` each film's amplifier time constant (s; infinite: DC coupled)."""
        if self.film_tau_s is not None:
            return self.film_tau_s
        return np.full((self.rows, self.cols, self.info.films), float(self.tau_s))

    @property
    def newtons_per_count(self) -> np.ndarray:
        """``(rows, cols, films)`` newtons per ADC count: channel 0 rigid film, 1 total film (one film: its own)."""
        vpc = np.asarray(self.info.volts_per_count)
        films = [self.total_mv_per_n] if self.force_only else [self.rigid_mv_per_n, self.total_mv_per_n]
        return vpc / (np.stack(films, axis=-1) * 1e-3)

    @property
    def full_scale_n(self) -> np.ndarray:
        """``(rows, cols, films)`` force at +32767 counts, per channel."""
        return 32767.0 * self.newtons_per_count

    def mismatch(self, info: DeviceInfo) -> str | None:
        """What a device declares (ADC scale, pitch) unlike this file, or None (float32-tolerant).

        The pipeline converts with the file, whose sensitivities were calibrated
        with its ADC scale; a difference is reported, not silently adopted.
        """
        words = []
        old = np.asarray(self.info.volts_per_count)
        new = np.asarray(info.volts_per_count, dtype=np.float64)
        if new.shape != old.shape or not np.allclose(new, old, rtol=1e-6, atol=0.0):
            words.append(f"volts_per_count {tuple(float(f'{v:.4g}') for v in new)} "
                         f"(file {tuple(float(f'{v:.4g}') for v in old)})")
        if not math.isclose(info.pitch_mm, self.info.pitch_mm, rel_tol=1e-6):
            words.append(f"pitch {info.pitch_mm:g} mm (file {self.info.pitch_mm:g} mm)")
        if not words:
            return None
        return (f"device {info.device_id or '?'} declares " + " and ".join(words)
                + f"; converting with device file {self.source or self.info.device_id}")

    def check_block(self, block: FrameBlock) -> None:
        """Raise if a block's device does not match this file's rows x cols, films and rate."""
        i = block.info
        if i.films != self.info.films:
            raise InvalidValueError(
                f"frames of {i.films} film{'s' if i.films > 1 else ''} per taxel do not match device file "
                f"{self.source or self.info.device_id} ({self.info.films}); load the device file for this sensor")
        if (i.rows, i.cols) != (self.rows, self.cols):
            raise InvalidValueError(
                f"frames of shape {i.rows}x{i.cols} do not match device file "
                f"{self.source or self.info.device_id} ({self.rows}x{self.cols}); "
                "load the device file for this array"
            )
        if i.sample_rate_hz != self.sample_rate_hz:
            raise InvalidValueError(
                f"frames at {i.sample_rate_hz:g} Hz do not match device file "
                f"{self.source or self.info.device_id} ({self.sample_rate_hz:g} Hz)"
            )


# Plausibility bounds: beyond them counts -> newtons overflows or divides by ~0.
MV_PER_N_RANGE = (1e-6, 1e6)
VOLTS_PER_COUNT_RANGE = (1e-12, 1.0)
MAX_TAU_S = 1e6
MAX_PITCH_MM = 1e3
AREA_RATIO_RANGE = (1e-3, 1e3)
MAX_MODULUS_KPA = 1e6
MAX_TAXELS_PER_SIDE = 64

DEVICE_FILE = FileSchema("device file", {
    "schema": Text(choices=(SCHEMA,), default=SCHEMA),
    "device": Table({
        "id": Text(default=""),
        "rows": Integer(1, MAX_TAXELS_PER_SIDE),
        "cols": Integer(1, MAX_TAXELS_PER_SIDE),
        "films": Integer(1, 2, default=2),
        "pitch_mm": Number(0.0, MAX_PITCH_MM, lo_open=True, unit="mm"),
        "sample_rate_hz": Number(0.0, lo_open=True, unit="Hz"),
        "volts_per_count": NumberList(*VOLTS_PER_COUNT_RANGE, max_len=2, unit="V"),
    }),
    "films": Table({
        "rigid_mv_per_n": NumberGrid(*MV_PER_N_RANGE, unit="mV/N", default=None),
        "total_mv_per_n": NumberGrid(*MV_PER_N_RANGE, unit="mV/N", default=None),
        "force_mv_per_n": NumberGrid(*MV_PER_N_RANGE, unit="mV/N", default=None),
        "noise_counts_rms": NumberList(0.0, 1e4, max_len=2, unit="counts", default=None),
    }),
    "amplifier": Table({
        "coupling": Text(choices=("charge", "dc"), default="charge"),
        "tau_s": Number(0.0, MAX_TAU_S, lo_open=True, unit="s", default=None),
    }),
    "sensor": Table({
        "area_ratio": Number(*AREA_RATIO_RANGE, default=None),
        "pillar_radius_mm": Number(0.0, MAX_PITCH_MM, lo_open=True, unit="mm", default=None),
        "compliant_modulus_kpa": Number(0.0, MAX_MODULUS_KPA, lo_open=True, unit="kPa", default=24.0),
        "compliant_thickness_mm": Number(0.0, MAX_PITCH_MM, lo_open=True, unit="mm", default=2.6),
    }),
    "tissue": Table({
        "nominal_thickness_mm": Number(0.0, MAX_PITCH_MM, lo_open=True, unit="mm", default=3.0),
        "thickness_sd_mm": Number(0.0, MAX_PITCH_MM, unit="mm", default=1.0),
    }),
    "jaw": Table({
        "gap_sd_mm": Number(0.0, MAX_PITCH_MM, unit="mm", default=0.05),
        "hinge_mm": Number(0.0, 1e4, lo_open=True, unit="mm", default=None),
    }, default=None),
    "calibration": Table({
        "max_age_days": Number(0.0, 36500.0, lo_open=True, unit="days", default=None),
    }, default=None),
    "wire": WIRE_SECTION,
})
# the films each kind of device names in [films]: the paper's two, or a force-only sensor's one
FILM_KEYS = {2: ("rigid_mv_per_n", "total_mv_per_n"), 1: ("force_mv_per_n",)}
DEFAULT_AREA_RATIO = 11.6  # of a force-only device, which has no rigid element (never used for a reading)


def _sensitivity(films: Section, key: str, rows: int, cols: int) -> np.ndarray:
    """One number for every taxel, or a rows x cols array (mV/N)."""
    arr = films[key]
    if arr.ndim == 0:
        return _readonly(np.full((rows, cols), float(arr)))
    if arr.shape != (rows, cols):
        films.out_of_range(key, f"has shape {arr.shape[0]}x{arr.shape[1]}, the device is {rows}x{cols}")
    return _readonly(arr)


def _area_ratio(sensor: Section, pitch_mm: float) -> float:
    """A = A_c/A_r from ``area_ratio``, or from ``pillar_radius_mm`` and the pitch (a cell of the taxel's
    area, pitch^2: A = pitch^2/(pi r^2) - 1); both given, they must agree to 1 %."""
    given, radius = sensor["area_ratio"], sensor["pillar_radius_mm"]
    if given is None and radius is None:
        sensor.malformed("area_ratio", "is missing: give area_ratio or pillar_radius_mm (the rigid pillar in its annulus)")
    if radius is None:
        return given
    cell = pitch_mm**2 / (math.pi * radius**2)
    if cell <= 1.0 + AREA_RATIO_RANGE[0]:
        sensor.out_of_range("pillar_radius_mm", f"leaves no annulus in a {pitch_mm:g} mm taxel "
                            f"(at most {pitch_mm / math.sqrt(math.pi * (1 + AREA_RATIO_RANGE[0])):.4g} mm)", radius)
    derived = cell - 1.0
    if given is not None and not math.isclose(given, derived, rel_tol=0.01):
        sensor.out_of_range("pillar_radius_mm", f"gives area ratio {derived:.4g} at pitch {pitch_mm:g} mm, "
                            f"but area_ratio is {given:g}; give one, or make them agree", radius)
    return derived


def parse_device_config(data: dict, source: str = "<memory>") -> DeviceConfig:
    """Validate a parsed device file (a dict as ``tomllib`` returns it)."""
    if isinstance(data, dict):
        # older device files have no [tissue] or [wire]; a force-only device needs no [sensor]
        force_only = isinstance(data.get("device"), dict) and data["device"].get("films") == 1
        data = {"tissue": {}, "wire": {}, **({"sensor": {"area_ratio": DEFAULT_AREA_RATIO}} if force_only else {}),
                **data}
    doc = DEVICE_FILE.check(data, source)
    dev = doc["device"]
    rows, cols, rate, films = dev["rows"], dev["cols"], dev["sample_rate_hz"], dev["films"]
    if len(dev["volts_per_count"]) != films:
        dev.out_of_range("volts_per_count", f"must hold one number per film ({films})",
                         list(dev["volts_per_count"]))
    try:
        info = DeviceInfo(rows, cols, rate, dev["volts_per_count"], dev["pitch_mm"], dev["id"], films)
    except InvalidValueError as e:
        doc.out_of_range("device", str(e))
    films_doc = doc["films"]
    for key in ("rigid_mv_per_n", "total_mv_per_n", "force_mv_per_n"):
        wanted = key in FILM_KEYS[films]
        if films_doc[key] is None and wanted:
            films_doc.malformed(key, f"is missing (a device with {films} film{'s' if films > 1 else ''} per "
                                     f"taxel gives {' and '.join(FILM_KEYS[films])})")
        if films_doc[key] is not None and not wanted:
            films_doc.out_of_range(key, f"does not apply to a device with {films} film{'s' if films > 1 else ''} "
                                        f"per taxel (it gives {' and '.join(FILM_KEYS[films])})")
    if films == 1:
        rigid, total = None, _sensitivity(films_doc, "force_mv_per_n", rows, cols)
    else:
        rigid = _sensitivity(films_doc, "rigid_mv_per_n", rows, cols)
        total = _sensitivity(films_doc, "total_mv_per_n", rows, cols)
    amp = doc["amplifier"]
    if amp["coupling"] == "dc":
        if amp["tau_s"] is not None:
            amp.out_of_range("tau_s", "does not apply to a DC-coupled sensor (coupling = \"dc\")", amp["tau_s"])
        tau_s = math.inf
    else:
        if amp["tau_s"] is None:
            amp.malformed("tau_s", "is missing (a charge amplifier's time constant; coupling = \"dc\" for a "
                                   "sensor without one)")
        tau_s = amp["tau_s"]
        if tau_s * rate < 10:
            amp.out_of_range(
                "tau_s", f"is {tau_s:g} s, shorter than 10 samples at {rate:g} Hz: "
                "the high-pass cannot be inverted")
    sensor, tissue, jaw = doc["sensor"], doc["tissue"], doc["jaw"] or {"gap_sd_mm": 0.05, "hinge_mm": None}
    wire = wire_for(doc["wire"], info)
    noise = films_doc["noise_counts_rms"] or (1.0,)
    noise = (noise[0], noise[-1])  # one number: both films
    area_ratio = (sensor["area_ratio"] or DEFAULT_AREA_RATIO) if films == 1 else _area_ratio(sensor, info.pitch_mm)
    return DeviceConfig(info, rigid, total, tau_s, area_ratio, source,
                        compliant_modulus_kpa=sensor["compliant_modulus_kpa"],
                        compliant_thickness_mm=sensor["compliant_thickness_mm"],
                        nominal_thickness_mm=tissue["nominal_thickness_mm"],
                        thickness_sd_mm=tissue["thickness_sd_mm"], wire=wire,
                        gap_sd_mm=jaw["gap_sd_mm"], hinge_mm=jaw["hinge_mm"], noise_counts_rms=noise,
                        calibration_max_age_days=None if doc["calibration"] is None
                        else doc["calibration"]["max_age_days"])


def load_device_config(path: str | Path | None = None) -> DeviceConfig:
    """Read and validate a device file; ``None`` loads the shipped default device."""
    p = Path(path) if path is not None else DEFAULT_DEVICE
    return parse_device_config(read_toml(p, "device file"), str(p))
