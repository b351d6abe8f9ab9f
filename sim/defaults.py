"""Where the simulator's defaults come from: the shipped device file and calibration.

The simulator must speak the same device and curve as the pipeline that reads
it, so both come from ``feedback`` (``load_device_config``, ``load_calibration``).
Until those exist on a branch, documented fallbacks stand in (``FALLBACK_*``).
"""

from __future__ import annotations

from devices.types import DeviceInfo

# Stand-ins used only while feedback.device_config / feedback.calibration are absent.
FALLBACK_INFO = DeviceInfo(rows=16, cols=8, sample_rate_hz=1000.0, volts_per_count=(1e-4, 1e-4),
                           pitch_mm=2.0, device_id="palpate-sim")
FALLBACK_SENSITIVITY_V_PER_N = (0.5, 0.5)
FALLBACK_HIGHPASS_TAU_S = (2.0, 2.0)


def device(path=None):
    """(DeviceInfo, FilmModel) of the shipped (or given) device file."""
    from sim.forward import FilmModel

    try:
        from feedback.device_config import load_device_config
    except ImportError:
        return FALLBACK_INFO, FilmModel(FALLBACK_SENSITIVITY_V_PER_N, FALLBACK_HIGHPASS_TAU_S)
    return films_from_config(load_device_config(path))


def films_from_config(config):
    """(DeviceInfo, FilmModel) from a ``feedback.device_config.DeviceConfig``."""
    from sim.forward import FilmModel

    return config.info, FilmModel(FALLBACK_SENSITIVITY_V_PER_N, FALLBACK_HIGHPASS_TAU_S)


def device_path():
    """The shipped device file, or None if this build has none."""
    from resources import resource_path

    path = resource_path("devices", "default.toml")
    return path if path.is_file() else None


def calibration_path():
    """The shipped calibration file, or None if this build has none."""
    from resources import resource_path

    path = resource_path("calibration", "default.toml")
    return path if path.is_file() else None


def curve(path=None):
    """The calibrated force-ratio curve (``force_ratio(modulus_kpa)``)."""
    try:
        from feedback.calibration import load_calibration
    except ImportError:
        from sim.forward import ModelCurve

        return ModelCurve()
    return load_calibration(path)
