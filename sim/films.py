"""The PVDF films and charge amplifier of the simulated jaw, from the device file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.errors import positive as _positive
from devices.types import RIGID_CHANNEL, TOTAL_CHANNEL

DEFAULT_NOISE_COUNTS_RMS = (1.0, 1.0)  # amplifier + ADC noise, counts rms (rigid, total)


@dataclass(frozen=True, eq=False)
class FilmModel:
    """PVDF films and charge amplifier: sensitivities (mV/N, a number or one per taxel), tau, noise.

    The numbers come from the device file (``FilmModel.from_device``) so the
    simulator runs forward exactly what the pipeline inverts.
    """

    rigid_mv_per_n: np.ndarray | float
    total_mv_per_n: np.ndarray | float
    tau_s: float
    noise_counts_rms: tuple[float, float] = DEFAULT_NOISE_COUNTS_RMS

    def __post_init__(self) -> None:
        for name in ("rigid_mv_per_n", "total_mv_per_n"):
            value = np.array(getattr(self, name), dtype=float)
            if not (np.all(np.isfinite(value)) and np.all(value > 0)):
                raise InvalidValueError(f"{name} must be positive and finite")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        _positive("tau_s", self.tau_s)
        noise = tuple(float(v) for v in self.noise_counts_rms)
        if len(noise) != 2:
            raise InvalidValueError(f"noise_counts_rms must have 2 values (rigid, total), got {noise!r}")
        for v in noise:
            _positive("noise_counts_rms", v, allow_zero=True)
        object.__setattr__(self, "noise_counts_rms", noise)

    @classmethod
    def from_device(cls, config, noise_counts_rms=DEFAULT_NOISE_COUNTS_RMS) -> FilmModel:
        """The films of a ``feedback.device_config.DeviceConfig``."""
        return cls(config.rigid_mv_per_n, config.total_mv_per_n, config.tau_s, noise_counts_rms)

    def volts_per_newton(self, shape: tuple[int, int]) -> np.ndarray:
        """``(rows, cols, 2)`` V/N; a per-taxel array of another shape falls back to its median."""
        out = np.empty((*shape, 2))
        for ch, mv in ((RIGID_CHANNEL, self.rigid_mv_per_n), (TOTAL_CHANNEL, self.total_mv_per_n)):
            if mv.ndim and mv.shape != shape:
                mv = np.median(mv)
            out[..., ch] = np.broadcast_to(mv, shape) * 1e-3
        return out
