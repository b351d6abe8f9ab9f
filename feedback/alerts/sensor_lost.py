"""Sensor lost: the source stalled or disconnected; only the source can clear it."""

from __future__ import annotations

from dataclasses import dataclass

from feedback.alerts.base import AlertKind, CuePolicy, Note, Sound, register
from feedback.types import Alert


@dataclass(frozen=True)
class SensorLostSettings:
    """No thresholds: the source's state decides (stalled or disconnected)."""


@register
class SensorLost(AlertKind):
    name = "sensor_lost"
    title = "sensor lost"
    Settings = SensorLostSettings
    source_driven = True
    cue = CuePolicy(Sound("sensor_lost", (Note(880.0, 0.0, 0.15), Note(440.0, 0.20, 0.15))),
                    priority=2, repeat_s=3.0)
    clear_cue = CuePolicy(Sound("sensor_back", (Note(440.0, 0.0, 0.10), Note(880.0, 0.14, 0.10))),
                          priority=3)

    def reset(self) -> None:
        """A new stream does not find a lost sensor again: only ``set_lost(False)`` clears it."""
        if not hasattr(self, "_active"):
            self._active = None

    def set_lost(self, lost: bool, t_s: float, device_time_s: float, reason: str = "") -> Alert | None:
        """Raise (``lost``) or clear; the edge, or None when nothing changed."""
        if lost and self._active is None:
            return self.raise_(t_s, device_time_s, f"sensor lost: {reason}" if reason else "sensor lost")
        if not lost and self._active is not None:
            return self.drop(t_s, device_time_s, "sensor back")
        return None

    def clear(self, t_s: float, device_time_s: float, why: str) -> Alert | None:
        """Stopped on purpose: nothing to warn about any more."""
        if self._active is None:
            return None
        return self.drop(t_s, device_time_s, f"sensor lost cleared: {why}")
