"""One clock for people: seconds from the stream's first frame (``t_s``), from the device's clock.

A live stream's ``t_s`` starts at 0 at its first frame and never goes back: when
the device clock does (the device restarted), ``t_s`` carries on from the
previous frame by the host's arrival times, as a recording's timeline does
(docs/recording.md). A replayed log is ``seekable``: its ``t_s`` is its own
timeline, the device time less the log's first frame, whatever order the
frames come in.
"""

from __future__ import annotations

import numpy as np


class StreamClock:
    """Maps device times (s) of consecutive frames to ``t_s``."""

    def __init__(self) -> None:
        self.reset()

    def reset(self, origin_device_s: float | None = None, seekable: bool = False) -> None:
        """Start afresh; ``origin_device_s`` is the device time of ``t_s = 0`` (default: the next frame)."""
        self._origin = None if origin_device_s is None else float(origin_device_s)
        self._seekable = bool(seekable)
        self._last: tuple[float, float, float] | None = None  # (device s, host s, t_s) of the newest frame

    @property
    def origin_device_s(self) -> float | None:
        return self._origin

    def map(self, device_s: np.ndarray, host_s: np.ndarray | None, period_s: float) -> np.ndarray:
        """``t_s`` of frames with these device (and host) times, in order; remembers the newest."""
        device_s = np.asarray(device_s, dtype=np.float64)
        if device_s.size == 0:
            return device_s.copy()
        if self._origin is None:
            self._origin = float(device_s[0])
        t = device_s - self._origin
        if not self._seekable:
            previous = self._last[0] if self._last is not None else -np.inf
            # frames whose time is before the one before them (np.diff(prepend=previous) < 0, without
            # its concatenation), looked for only if there are any
            back = ()
            if device_s[0] < previous or (device_s.size > 1 and (device_s[1:] < device_s[:-1]).any()):
                back = np.flatnonzero(np.diff(device_s, prepend=previous) < 0)
            for j in back:  # rare: the device restarted its clock
                before_t = t[j - 1] if j > 0 else self._last[2]
                before_host = (host_s[j - 1] if j > 0 else self._last[1]) if host_s is not None else None
                step = period_s if host_s is None else max(float(host_s[j] - before_host), period_s)
                shift = before_t + step - t[j]
                t[j:] += shift
                self._origin -= shift
        host_last = float(host_s[-1]) if host_s is not None else float("nan")
        self._last = (float(device_s[-1]), host_last, float(t[-1]))
        return t
