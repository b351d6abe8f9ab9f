"""Where the simulator's defaults come from: the shipped device file (and where the calibration is).

The simulator speaks the same device as the pipeline that reads it, so the
device comes from ``feedback.device_config``, loaded once per process. It never
loads the calibration (an import-linter contract): only its path, to attach it
to recordings.
"""

from __future__ import annotations

import functools
from pathlib import Path

from devices.types import DeviceInfo
from feedback.device_config import DEFAULT_DEVICE, load_device_config
from resources import resource_path
from sim.films import DEFAULT_NOISE_COUNTS_RMS, FilmModel


@functools.lru_cache(maxsize=4)
def device_config(path: str | None = None):
    return load_device_config(path)


def device(path: str | Path | None = None, noise_counts_rms=None):
    """(DeviceInfo, FilmModel) of the shipped (or given) device file."""
    return simulated_device(device_config(None if path is None else str(path)), noise_counts_rms)


def simulated_device(config, noise_counts_rms=None):
    """(DeviceInfo, FilmModel) of a loaded device file (``feedback.device_config.DeviceConfig``)."""
    return config.info, FilmModel.from_device(config, noise_counts_rms or DEFAULT_NOISE_COUNTS_RMS)


def device_info_like(info: DeviceInfo | None, path: str | Path | None = None) -> DeviceInfo:
    """The device file's DeviceInfo with the rows, cols and rate of ``info`` (e.g. an emulator's)."""
    base = device_config(None if path is None else str(path)).info
    if info is None or (info.rows, info.cols, info.sample_rate_hz) == (base.rows, base.cols, base.sample_rate_hz):
        return base
    # another shape or rate is another device: it keeps its own id, not the file's
    return DeviceInfo(info.rows, info.cols, info.sample_rate_hz, base.volts_per_count, base.pitch_mm,
                      info.device_id or base.device_id)


def device_path() -> Path | None:
    """The shipped device file, or None if this build has none."""
    return DEFAULT_DEVICE if DEFAULT_DEVICE.is_file() else None


def calibration_path() -> Path | None:
    """The shipped calibration file, or None if this build has none."""
    path = resource_path("calibration", "default.toml")  # the file feedback.calibration loads by default
    return path if path.is_file() else None
