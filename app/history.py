"""What the window remembers of a session: a time-bounded history and the rates it shows (Qt-free)."""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

from feedback.types import TactileMap


class History:
    """Ring buffer of (time, grasp force, force-ratio map) bounded by a time window."""

    def __init__(self, window_s: float = 10.0, capacity: int = 4096) -> None:
        if not window_s > 0:
            raise ValueError(f"history window_s must be positive, got {window_s!r}")
        self.window_s = float(window_s)
        self.capacity = int(capacity)
        self._time = np.full(self.capacity, np.nan)
        self._force = np.full(self.capacity, np.nan)
        self._ratio: np.ndarray | None = None
        self._n = 0
        self._head = 0

    def clear(self) -> None:
        self._n = 0
        self._head = 0
        self._ratio = None

    def append(self, maps: list[TactileMap]) -> None:
        if not maps:
            return
        shape = maps[0].force_ratio.shape
        if self._ratio is None or self._ratio.shape[1:] != shape:
            self._ratio = np.full((self.capacity, *shape), np.nan, dtype=np.float32)
            self._n = self._head = 0
        for m in maps[-self.capacity:]:
            i = self._head
            self._time[i] = m.t_s
            self._force[i] = m.grasp_force_n if m.live else np.nan
            self._ratio[i] = m.force_ratio if m.live else np.nan
            self._head = (i + 1) % self.capacity
            self._n = min(self._n + 1, self.capacity)

    def series(self, taxel: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(time_s, grasp_force_n, ratio of ``taxel``) within the window, oldest first."""
        if self._n == 0 or self._ratio is None:
            empty = np.empty(0)
            return empty, empty, empty
        order = (np.arange(self._n) + (self._head - self._n)) % self.capacity
        t = self._time[order]
        keep = t >= t[-1] - self.window_s
        order = order[keep]
        ratio = (self._ratio[order, taxel[0], taxel[1]].astype(float) if taxel is not None
                 else np.full(order.size, np.nan))
        return self._time[order], self._force[order], ratio


@dataclass
class Rates:
    """Frame rate of the source, GUI render rate and arrival-to-pixels latency."""

    source_fps: float = 0.0
    render_fps: float = 0.0
    latency_ms: float = float("nan")
    latencies_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))
