"""A stream that repeats: a cycle of frames, made once, read by frame index (the emulator's precomputed stream).

A real sensor costs its host only the bytes it sends. An emulator that simulated
and encoded every frame as it went cost the host more than the program it
feeds (64x64 at 1 kHz: 42 % of a core, benchmarks/bench_emulator.py). What an
emulated grasp sends repeats: the grasp cycle's frames, and a noise table as
long as the cycle (``MIN_CYCLE_S`` at least). ``FrameCycle`` holds them, made
once: frame ``k`` of the stream is ``counts[k % period]``, so frames depend only
on the seed and the frame index, never on how the stream is read or chopped. An
encoder's ``cycle(counts)`` encodes the table once (``devices.decoders``), and
the emulator only stamps sequence numbers, times and checksums.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.types import DeviceInfo

MIN_CYCLE_S = 2.0  # a noise table this long at least: longer than any window the pipeline reads
MAX_CYCLE_BYTES = 96 << 20  # counts of a cycle held in memory, at most (a 64x64 cycle of 2.8 s is 46 MB)
INT16_MIN, INT16_MAX = -32768, 32767


@dataclass(frozen=True)
class FrameCycle:
    """``counts`` (period, rows, cols, films) int16 repeated for ever; ``jaw_gaps_mm`` per frame or None."""

    info: DeviceInfo
    counts: np.ndarray
    jaw_gaps_mm: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.counts.dtype != np.int16 or self.counts.shape[1:] != self.info.shape or not len(self.counts):
            raise InvalidValueError(f"a frame cycle is int16 (n, {', '.join(map(str, self.info.shape))}), "
                                    f"got {self.counts.dtype} {self.counts.shape}")
        if self.jaw_gaps_mm is not None and self.jaw_gaps_mm.shape != (len(self.counts),):
            raise InvalidValueError("a frame cycle's jaw gaps are one per frame")
        self.counts.flags.writeable = False

    @property
    def period(self) -> int:
        return int(self.counts.shape[0])

    @classmethod
    def from_period(cls, info: DeviceInfo, clean_counts, noise_counts_rms, seed: int,
                    jaw_gaps_mm: np.ndarray | None = None, min_s: float = MIN_CYCLE_S) -> FrameCycle:
        """One period of noise-free counts, repeated for at least ``min_s`` with a seeded noise table.

        ``clean_counts``: the period as an array ``(period, *info.shape)`` or as an
        iterable of consecutive chunks of it (made as they are needed: a 64x64
        period of float64 would be twice the table). ``jaw_gaps_mm``: one per frame
        of the period, or None. ``noise_counts_rms`` broadcasts to a frame; the
        noise is float32 standard normal draws in frame order
        (``numpy.random.default_rng(seed)``), rounded and saturated to int16 as an ADC does.
        """
        rng = np.random.default_rng(seed)
        rms = np.asarray(noise_counts_rms, dtype=np.float32)
        chunks = [clean_counts] if isinstance(clean_counts, np.ndarray) else clean_counts
        rows: list[np.ndarray] = []
        kept: list[np.ndarray] = []  # the clean period, kept only if it must be laid down again
        for chunk in chunks:
            chunk = np.asarray(chunk, dtype=np.float32)
            rows.append(_noisy(chunk, rng, rms))
            kept.append(chunk)
            if not _needs_laps(info, sum(len(r) for r in rows), min_s):
                kept = []  # already longer than min_s (the common case: a grasp cycle of seconds)
        period = sum(len(r) for r in rows)
        if period == 0:
            raise InvalidValueError("a frame cycle needs at least one frame")
        laps = max(1, math.ceil(min_s * info.sample_rate_hz / period))
        clean = np.concatenate(kept) if laps > 1 else None
        counts = np.empty((laps * period, *info.shape), np.int16)
        np.concatenate(rows, out=counts[:period])
        del rows
        for lap in range(1, laps):
            counts[lap * period:(lap + 1) * period] = _noisy(clean, rng, rms)
        gaps = None if jaw_gaps_mm is None else np.tile(np.asarray(jaw_gaps_mm, dtype=float), laps)
        return cls(info, counts, gaps)


def _noisy(clean: np.ndarray, rng: np.random.Generator, rms: np.ndarray) -> np.ndarray:
    noise = rng.standard_normal(clean.shape, dtype=np.float32)
    noise *= rms
    noise += clean
    np.rint(noise, out=noise)
    np.clip(noise, INT16_MIN, INT16_MAX, out=noise)
    return noise.astype(np.int16)


def _needs_laps(info: DeviceInfo, frames: int, min_s: float) -> bool:
    return frames < min_s * info.sample_rate_hz


def cycle_fits(info: DeviceInfo, period_frames: int, min_s: float = MIN_CYCLE_S) -> bool:
    """Whether a cycle of ``period_frames`` (repeated to ``min_s``) fits ``MAX_CYCLE_BYTES``."""
    laps = max(1, math.ceil(min_s * info.sample_rate_hz / period_frames))
    return laps * period_frames * info.taxels * info.films * 2 <= MAX_CYCLE_BYTES


class CycleGenerator:
    """A ``FrameGenerator`` of a ``FrameCycle``: frame k of the stream is ``cycle.counts[k % period]``."""

    def __init__(self, cycle: FrameCycle) -> None:
        self.cycle = cycle
        self._next = 0
        self._last_rows: np.ndarray | None = None

    @property
    def info(self) -> DeviceInfo:
        return self.cycle.info

    def take(self, n: int) -> np.ndarray:
        """The table rows of the next ``n`` frames (what ``generate`` returns the counts of)."""
        first = self._next % self.cycle.period
        self._next += n
        rows = np.arange(first, first + n, dtype=np.int64)
        if first + n > self.cycle.period:
            rows %= self.cycle.period
        self._last_rows = rows
        return rows

    def generate(self, n: int) -> np.ndarray:
        return self.cycle.counts[self.take(n)]

    def last_jaw_gaps_mm(self) -> np.ndarray | None:
        """The jaw gap (mm) at each frame of the last ``take`` or ``generate`` (None: no jaw)."""
        gaps = self.cycle.jaw_gaps_mm
        return None if gaps is None or self._last_rows is None else gaps[self._last_rows]
