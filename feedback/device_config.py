"""Device files: what an array is and how its film voltages become newtons.

A device file (TOML, ``resources/devices/*.toml``) gives the array's shape, rate,
ADC scale, taxel pitch, both films' sensitivities (mV/N, one number or one per
taxel), the charge amplifier's high-pass time constant and the sensor's area
ratio. The pipeline converts counts to newtons with it; the simulator runs the
same numbers forward. See docs/pipeline.md for where the defaults come from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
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
    """A validated device file. Sensitivity arrays are ``(rows, cols)`` mV/N, read-only."""

    info: DeviceInfo
    rigid_mv_per_n: np.ndarray
    total_mv_per_n: np.ndarray
    tau_s: float
    area_ratio: float
    source: str = ""

    def __post_init__(self) -> None:
        shape = (self.info.rows, self.info.cols)
        for name in ("rigid_mv_per_n", "total_mv_per_n"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim == 0:
                arr = np.full(shape, float(arr))
            if arr.shape != shape:
                raise InvalidValueError(f"{name} has shape {arr.shape}, the device is {shape[0]}x{shape[1]}")
            if not (np.isfinite(arr).all() and (arr > 0).all()):
                raise InvalidValueError(f"{name} must be positive and finite (mV/N) on every taxel")
            object.__setattr__(self, name, _readonly(arr))
        for name in ("tau_s", "area_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidValueError(f"{name} must be positive and finite, got {v!r}")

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
    def newtons_per_count(self) -> np.ndarray:
        """``(rows, cols, 2)`` newtons per ADC count, channel 0 rigid film, 1 total film."""
        vpc = np.asarray(self.info.volts_per_count)
        sens_v_per_n = np.stack([self.rigid_mv_per_n, self.total_mv_per_n], axis=-1) * 1e-3
        return vpc / sens_v_per_n

    @property
    def full_scale_n(self) -> np.ndarray:
        """``(rows, cols, 2)`` force at +32767 counts, per channel."""
        return 32767.0 * self.newtons_per_count

    def mismatch(self, info: DeviceInfo) -> str | None:
        """What a device declares (ADC scale, pitch) unlike this file, or None (float32-tolerant).

        The pipeline converts with the file, whose sensitivities were calibrated
        with its ADC scale; a difference is reported, not silently adopted.
        """
        words = []
        old = np.asarray(self.info.volts_per_count)
        new = np.asarray(info.volts_per_count, dtype=np.float64)
        if not np.allclose(new, old, rtol=1e-6, atol=0.0):
            words.append(f"volts_per_count {tuple(float(f'{v:.4g}') for v in new)} "
                         f"(file {tuple(float(f'{v:.4g}') for v in old)})")
        if not math.isclose(info.pitch_mm, self.info.pitch_mm, rel_tol=1e-6):
            words.append(f"pitch {info.pitch_mm:g} mm (file {self.info.pitch_mm:g} mm)")
        if not words:
            return None
        return (f"device {info.device_id or '?'} declares " + " and ".join(words)
                + f"; converting with device file {self.source or self.info.device_id}")

    def check_block(self, block: FrameBlock) -> None:
        """Raise if a block's device does not match this file's rows x cols and rate."""
        i = block.info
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


def _where(path: str, key: str) -> str:
    return f"device file {path}: {key}"


# Plausibility bounds: beyond them counts -> newtons overflows or divides by ~0.
MV_PER_N_RANGE = (1e-6, 1e6)
VOLTS_PER_COUNT_RANGE = (1e-12, 1.0)
MAX_TAU_S = 1e6
MAX_PITCH_MM = 1e3
AREA_RATIO_RANGE = (1e-3, 1e3)


def _number(table: dict, key: str, path: str, section: str, *, positive: bool = True,
            lo: float | None = None, hi: float | None = None) -> float:
    if key not in table:
        raise FileFormatError(f"{_where(path, f'[{section}] {key}')} is missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FileFormatError(f"{_where(path, f'[{section}] {key}')} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise InvalidValueError(
            f"{_where(path, f'[{section}] {key}')} must be a positive finite number, got {value!r}"
        )
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"at most {hi:g}" if lo is None else f"in {lo:g}..{hi:g}"
        raise InvalidValueError(f"{_where(path, f'[{section}] {key}')} must be {rng}, got {value!r}")
    return value


def _integer(table: dict, key: str, path: str, section: str) -> int:
    if key not in table:
        raise FileFormatError(f"{_where(path, f'[{section}] {key}')} is missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 64:
        raise InvalidValueError(
            f"{_where(path, f'[{section}] {key}')} must be an integer in 1..64, got {value!r}"
        )
    return value


def _sensitivity(table: dict, key: str, path: str, rows: int, cols: int) -> np.ndarray:
    """A scalar or a rows x cols array of positive mV/N."""
    name = _where(path, f"[films] {key}")
    if key not in table:
        raise FileFormatError(f"{name} is missing")
    value = table[key]
    if isinstance(value, bool):
        raise FileFormatError(f"{name} must be a number or a {rows}x{cols} array of numbers")
    if isinstance(value, int | float):
        arr = np.full((rows, cols), float(value))
    else:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise FileFormatError(
                f"{name} must be a number or a {rows}x{cols} array of numbers"
            ) from None
        if arr.shape != (rows, cols):
            raise InvalidValueError(
                f"{name} has shape {'x'.join(map(str, arr.shape)) or 'scalar'}, "
                f"the device is {rows}x{cols}"
            )
    lo, hi = MV_PER_N_RANGE
    bad = ~np.isfinite(arr) | (arr <= 0) | (arr < lo) | (arr > hi)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InvalidValueError(
            f"{name} must be positive and finite, in {lo:g}..{hi:g} mV/N, got {float(arr[r, c])!r} "
            f"at taxel ({r}, {c})"
        )
    return _readonly(arr)


def parse_device_config(data: dict, source: str = "<memory>") -> DeviceConfig:
    """Validate a parsed device file (a dict as ``tomllib`` returns it)."""
    schema = data.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise FileFormatError(f"device file {source}: schema must be {SCHEMA!r}, got {schema!r}")
    sections = {}
    for section in ("device", "films", "amplifier", "sensor"):
        table = data.get(section)
        if not isinstance(table, dict):
            raise FileFormatError(f"device file {source}: section [{section}] is missing")
        sections[section] = table
    dev = sections["device"]
    rows = _integer(dev, "rows", source, "device")
    cols = _integer(dev, "cols", source, "device")
    pitch_mm = _number(dev, "pitch_mm", source, "device", hi=MAX_PITCH_MM)
    rate = _number(dev, "sample_rate_hz", source, "device")
    device_id = dev.get("id", "")
    if not isinstance(device_id, str):
        raise FileFormatError(f"device file {source}: [device] id must be a string")
    vpc = dev.get("volts_per_count")
    if (
        not isinstance(vpc, list)
        or len(vpc) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vpc)
        or not all(math.isfinite(v) and VOLTS_PER_COUNT_RANGE[0] <= v <= VOLTS_PER_COUNT_RANGE[1]
                   for v in vpc)
    ):
        raise InvalidValueError(
            f"device file {source}: [device] volts_per_count must be two positive numbers "
            f"[rigid, total] in {VOLTS_PER_COUNT_RANGE[0]:g}..{VOLTS_PER_COUNT_RANGE[1]:g} V, got {vpc!r}"
        )
    try:
        info = DeviceInfo(rows, cols, rate, (float(vpc[0]), float(vpc[1])), pitch_mm, device_id)
    except InvalidValueError as e:
        raise InvalidValueError(f"device file {source}: [device] {e}") from None
    rigid = _sensitivity(sections["films"], "rigid_mv_per_n", source, rows, cols)
    total = _sensitivity(sections["films"], "total_mv_per_n", source, rows, cols)
    tau_s = _number(sections["amplifier"], "tau_s", source, "amplifier", hi=MAX_TAU_S)
    if tau_s * rate < 10:
        raise InvalidValueError(
            f"device file {source}: [amplifier] tau_s = {tau_s:g} s is shorter than 10 samples "
            f"at {rate:g} Hz; the high-pass cannot be inverted"
        )
    area_ratio = _number(sections["sensor"], "area_ratio", source, "sensor",
                         lo=AREA_RATIO_RANGE[0], hi=AREA_RATIO_RANGE[1])
    return DeviceConfig(info, rigid, total, tau_s, area_ratio, source)


def load_device_config(path: str | Path | None = None) -> DeviceConfig:
    """Read and validate a device file; ``None`` loads the shipped default device."""
    p = Path(path) if path is not None else DEFAULT_DEVICE
    return parse_device_config(read_toml(p, "device file"), str(p))
