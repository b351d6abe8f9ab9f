"""Grasp profiles: the jaw force against time that the forward model squeezes with, and how far it opens."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.errors import positive as _positive


@dataclass(frozen=True)
class GraspProfile:
    """Jaw force against time: open, close, hold (optionally vibrating), release, repeat.

    Times in seconds from the profile's start. ``continuous=True`` closes once
    and then holds (and vibrates) for ever: the streaming mode. Ramps are raised
    cosines, so force and its rate are continuous at the ends of a ramp.

    Defaults (6 N squeeze, 1.5 N vibration at 10 Hz) put every taxel of the
    default 16 x 8 jaw on tissue of 5-100 kPa above the pipeline's contact
    (20 mN) and dynamic-amplitude (3 mN rms) gates, and stay below its 12 N
    overforce alarm; see docs/simulator.md.

    While the force is zero the jaw is off the tissue by ``open_stroke_mm``
    times ``opening(t)``: in each cycle's open phase it lifts off the tissue and
    comes back down to touch it as the close begins (a continuous hold starts
    fully open and comes down over ``open_s``).
    """

    target_force_n: float = 6.0
    open_s: float = 0.2
    close_s: float = 0.3
    hold_s: float = 2.0
    release_s: float = 0.3
    vibration_hz: float = 10.0
    vibration_n: float = 1.5
    repeat: bool = True
    continuous: bool = False
    open_stroke_mm: float = 5.0

    def __post_init__(self) -> None:
        _positive("target_force_n", self.target_force_n, allow_zero=True)
        for name in ("open_s", "hold_s", "vibration_hz", "vibration_n", "open_stroke_mm"):
            _positive(name, getattr(self, name), allow_zero=True)
        for name in ("close_s", "release_s"):
            _positive(name, getattr(self, name))
        if self.vibration_n > self.target_force_n:
            raise InvalidValueError(
                f"vibration_n ({self.vibration_n} N) must not exceed target_force_n "
                f"({self.target_force_n} N): the jaw cannot pull"
            )

    @classmethod
    def hold_and_vibrate(cls, target_force_n: float = 6.0, vibration_n: float = 1.5,
                         vibration_hz: float = 10.0, close_s: float = 0.3) -> GraspProfile:
        """Close once, then hold at ``target_force_n`` vibrating for ever (streaming mode)."""
        return cls(target_force_n=target_force_n, open_s=0.0, close_s=close_s,
                   vibration_hz=vibration_hz, vibration_n=vibration_n, continuous=True)

    def opening(self, t_s) -> np.ndarray:
        """How far the jaw is off the tissue (0 touching .. 1 the full stroke) at times ``t_s``.

        Non-zero only in the open phase, where the force is zero; a raised cosine,
        so the jaw comes down to the tissue at zero speed as the close begins.
        """
        t = np.asarray(t_s, dtype=float)
        if self.open_s <= 0:
            return np.zeros_like(t)
        if self.repeat and not self.continuous:
            t = np.where(t >= 0, np.mod(t, self.period_s), t)
        u = np.clip(t / self.open_s, 0.0, 1.0)
        lift = np.cos(0.5 * np.pi * u) ** 2 if self.continuous else np.sin(np.pi * u) ** 2
        return np.where((t >= 0) & (t < self.open_s), lift, 0.0)

    @property
    def period_s(self) -> float:
        """Length of one grasp cycle (infinite in continuous mode)."""
        if self.continuous:
            return math.inf
        return self.open_s + self.close_s + self.hold_s + self.release_s

    def force_n(self, t_s) -> np.ndarray:
        """Jaw force (N) at times ``t_s`` (any shape); zero before the profile starts."""
        t = np.asarray(t_s, dtype=float)
        if self.repeat and not self.continuous:
            t = np.where(t >= 0, np.mod(t, self.period_s), t)
        t_close = self.open_s
        t_hold = t_close + self.close_s
        t_release = t_hold + self.hold_s
        t_end = t_release + self.release_s
        f = self.target_force_n

        def ramp(u):
            return 0.5 * (1.0 - np.cos(np.pi * np.clip(u, 0.0, 1.0)))

        closing = f * ramp((t - t_close) / self.close_s)
        vib = self.vibration_n * np.sin(2 * np.pi * self.vibration_hz * (t - t_hold))
        holding = f + vib
        if self.continuous:
            return np.where(t < t_hold, closing, holding)
        release_from = f + self.vibration_n * np.sin(2 * np.pi * self.vibration_hz * self.hold_s)
        releasing = release_from * (1.0 - ramp((t - t_release) / self.release_s))
        return np.select(
            [t < t_close, t < t_hold, t < t_release, t < t_end],
            [np.zeros_like(t), closing, holding, releasing],
            default=0.0,
        )
