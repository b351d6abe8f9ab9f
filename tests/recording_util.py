"""Shared helpers for the recording and replay tests: synthetic frames and a paced source."""

from __future__ import annotations

import threading
import time

import numpy as np

from devices.log import LogWriter
from devices.types import DeviceInfo, FrameBlock, SourceState, SourceStats, StateChange, StateLog

INFO = DeviceInfo(rows=16, cols=8, sample_rate_hz=1000.0, volts_per_count=(1e-4, 2.5e-4),
                  pitch_mm=2.5, device_id="test-array")


def synthetic_block(n: int, info: DeviceInfo = INFO, seed: int = 0, first: int = 0,
                    gap_at: int | None = None, gap_frames: int = 0) -> FrameBlock:
    """n frames of random counts (full int16 range) with seq/device time, optional gap."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(-32768, 32768, (n, *info.shape), dtype=np.int16)
    seq = np.arange(first, first + n, dtype=np.int64)
    if gap_at is not None:
        seq[gap_at:] += gap_frames
    period_us = 1e6 / info.sample_rate_hz
    dev = np.rint(seq * period_us).astype(np.uint64)
    host = 1000.0 + seq / info.sample_rate_hz
    return FrameBlock(info, counts, (seq % 2**32).astype(np.uint32), dev, host)


def pump(source, recorder) -> threading.Thread:
    """Hand ``recorder`` (started) every block ``source`` (started) delivers, on a daemon thread, until
    the recorder stops: what a session does, without the pipeline."""

    def run() -> None:
        while recorder.running:
            block = source.read(0.02)
            if block is not None and len(block):
                recorder.submit(block)

    thread = threading.Thread(target=run, name="pump", daemon=True)
    thread.start()
    return thread


def write_log(path, block: FrameBlock, chop: int = 37, **kw) -> None:
    """Write ``block`` as a log, handed over in pieces of ``chop`` frames."""
    with LogWriter(path, block.info, source="test", **kw) as w:
        for a in range(0, len(block), chop):
            w.write_block(block.slice(a, min(a + chop, len(block))))


class PacedSource:
    """A FrameSource that makes deterministic frames at the device rate, on its own thread.

    Frame k has counts ``(k + taxel) % 30000`` so a test can check any frame it reads back.
    """

    def __init__(self, info: DeviceInfo = INFO) -> None:
        self._info = info
        self._state = SourceState.CONNECTING
        self._stats = SourceStats()
        self._changes = StateLog()
        self._lock = threading.Lock()
        self._made = 0
        self._t0 = 0.0
        self.error = None  # what ended it (FrameSource); this one never fails
        self._taxel = np.arange(info.taxels * info.films).reshape(info.shape)

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def state(self) -> SourceState:
        return self._state

    @property
    def stats(self) -> SourceStats:
        return self._stats.snapshot()

    @property
    def t0(self) -> float:
        return self._t0

    def _set_state(self, state: SourceState) -> None:
        self._state = state
        self._changes.append(StateChange(state, time.monotonic(), state.value))

    def state_changes(self) -> list[StateChange]:
        out = list(self._changes.changes)
        self._changes.changes.clear()
        return out

    def status_messages(self) -> list:
        return []

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._set_state(SourceState.STREAMING)

    def frames_due(self) -> int:
        return int((time.monotonic() - self._t0) * self._info.sample_rate_hz)

    def read(self, timeout: float = 0.0) -> FrameBlock | None:
        if timeout > 0:
            time.sleep(timeout)
        with self._lock:
            due = self.frames_due()
            if due <= self._made:
                return None
            k = np.arange(self._made, due)
            self._made = due
        self._stats.frames += len(k)
        return expected_frames(k, self._info, self._t0)

    def stop(self) -> None:
        self._set_state(SourceState.STOPPED)


def expected_frames(k: np.ndarray, info: DeviceInfo = INFO, t0: float = 0.0) -> FrameBlock:
    taxel = np.arange(info.taxels * info.films).reshape(info.shape)
    counts = ((k[:, None, None, None] + taxel[None]) % 30000).astype(np.int16)
    rate = info.sample_rate_hz
    return FrameBlock(info, counts, (k % 2**32).astype(np.uint32),
                      np.rint(k * 1e6 / rate).astype(np.uint64), t0 + k / rate)
