"""The emulator's built-in signal: a documented stand-in for tissue (``docs/protocol.md``)."""

from __future__ import annotations

import numpy as np

from devices.frame_cycle import MIN_CYCLE_S, FrameCycle, cycle_fits
from devices.types import DeviceInfo


class SyntheticGenerator:
    """A documented stand-in for tissue: every taxel vibrates at ``vibration_hz``.

    The total-force film (channel 1) sees ``amplitude_counts * sin(2 pi f t)``;
    the rigid-element film (channel 0) sees the same times a force ratio that
    varies over the array: ``ratio_min`` at the edges rising to ``ratio_max`` in
    a Gaussian bump (a hard inclusion) centred at 60 % of the jaw's length and
    the middle of its width, sigma 20 % of the array. Gaussian noise of
    ``noise_counts`` rms is added to both channels (seeded, reproducible).
    """

    def __init__(
        self,
        info: DeviceInfo,
        *,
        vibration_hz: float = 10.0,
        amplitude_counts: float = 8000.0,
        ratio_min: float = 0.08,
        ratio_max: float = 0.45,
        noise_counts: float = 20.0,
        seed: int = 0,
    ) -> None:
        self._info = info
        self.vibration_hz = vibration_hz
        self.amplitude_counts = amplitude_counts
        self.noise_counts = noise_counts
        r = (np.arange(info.rows) + 0.5) / info.rows
        c = (np.arange(info.cols) + 0.5) / info.cols
        d2 = (r[:, None] - 0.6) ** 2 + (c[None, :] - 0.5) ** 2
        self.ratio = ratio_min + (ratio_max - ratio_min) * np.exp(-d2 / (2 * 0.2**2))
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._next = 0

    @property
    def info(self) -> DeviceInfo:
        return self._info

    def last_jaw_gaps_mm(self) -> None:
        """The test pattern has no jaw."""
        return None

    def _clean(self, first: int, n: int) -> np.ndarray:
        t_s = (first + np.arange(n)) / self._info.sample_rate_hz
        total = self.amplitude_counts * np.sin(2 * np.pi * self.vibration_hz * t_s)
        out = np.empty((n, self._info.rows, self._info.cols, 2))
        out[..., 1] = total[:, None, None]
        out[..., 0] = total[:, None, None] * self.ratio
        return out

    def frame_cycle(self, min_s: float = MIN_CYCLE_S) -> FrameCycle | None:
        """The pattern from frame 0 as one vibration period repeated with a noise table of ``min_s``
        (``palpate emulate``); None if the period is no whole number of frames."""
        period = self._info.sample_rate_hz / self.vibration_hz if self.vibration_hz > 0 else 1.0
        if self._next != 0 or abs(period - round(period)) > 1e-9 or not cycle_fits(self._info, round(period), min_s):
            return None
        return FrameCycle.from_period(self._info, self._clean(0, round(period)), self.noise_counts, self._seed,
                                      None, min_s)

    def generate(self, n: int) -> np.ndarray:
        out = self._clean(self._next, n)
        self._next += n
        if self.noise_counts:
            out += self._rng.normal(0.0, self.noise_counts, out.shape)
        return np.clip(np.rint(out), -32768, 32767).astype(np.int16)


def default_info(rows: int = 16, cols: int = 8, rate_hz: float = 1000.0) -> DeviceInfo:
    """The emulator's DeviceInfo: a 16 x 8 array at 1 kHz, 2.5 mm pitch, 16-bit ADC over +-5 V."""
    return DeviceInfo(rows, cols, float(rate_hz), (5.0 / 32768, 5.0 / 32768), 2.5, "palpate-emulator")
