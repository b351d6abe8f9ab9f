"""Silent zeros are a fault: frames that parse to all zeros, and channels stuck at one value.

A board whose ADC is unplugged, or whose values the decoder reads from the
wrong place, often sends well-formed frames of zeros or of a constant: nothing
is rejected, and the picture is empty without a word. ``SilenceCheck`` counts
the all-zero frames and finds the channels that have not changed for
``stuck_after_frames`` frames (``palpate probe`` shows both; the count is the
source's ``stats.zero_frames``). An unloaded force-only sensor with a noise
threshold legitimately reads zeros: the count says so, it refuses nothing.
"""

from __future__ import annotations

import numpy as np

STUCK_AFTER_S = 2.0
MIN_STUCK_FRAMES = 50


def stuck_after_frames(rate_hz: float) -> int:
    return max(int(STUCK_AFTER_S * rate_hz), MIN_STUCK_FRAMES)


class SilenceCheck:
    """All-zero frames counted, and each channel's run of frames without a change, of one device's frames."""

    def __init__(self, stuck_after: int) -> None:
        self.stuck_after = stuck_after
        self.zero_frames = 0
        self._shape: tuple[int, ...] | None = None
        self._last: np.ndarray | None = None
        self._run: np.ndarray | None = None  # frames since each channel last changed

    def add(self, counts: np.ndarray) -> int:
        """Frames ``(n, rows, cols, films)``; returns how many of them were all zeros.

        A channel changes, for this count, when a block's last frame differs from the
        previous block's: one comparison per block, not per frame (a channel that
        varies at all differs between two frames milliseconds apart; one stuck at a
        value never does).
        """
        n = counts.shape[0]
        if n == 0:
            return 0
        flat = counts.reshape(n, -1)
        last = flat[-1]
        if counts.shape[1:] != self._shape:
            self._shape = counts.shape[1:]
            self._last = flat[0].copy()
            self._run = np.zeros(flat.shape[1], np.int64)
        zeros = n - int(np.count_nonzero(flat.any(axis=1)))
        self.zero_frames += zeros
        changed = last != self._last
        self._run = np.where(changed, 0, self._run + n)
        self._last = last.copy()
        return zeros

    def stuck(self) -> np.ndarray:
        """Indices ``(k, 3)`` (row, col, film) of the channels unchanged for ``stuck_after`` frames or more."""
        if self._run is None:
            return np.zeros((0, 3), np.int64)
        flat = np.flatnonzero(self._run >= self.stuck_after)
        return np.stack(np.unravel_index(flat, self._shape), axis=1) if flat.size else np.zeros((0, 3), np.int64)
