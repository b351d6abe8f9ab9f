"""``SimulatedSource``: any ``FrameGenerator`` (usually a ``TissueSimulator``) as a ``FrameSource``.

A worker thread asks the generator for blocks of ``block_frames`` and hands them
over through a bounded queue, paced in real time (each block is released when
its last frame would have been sampled) or as fast as the consumer takes them.
In real time a consumer that falls behind loses the oldest blocks (counted in
``stats.dropped``; the sequence numbers show the gap), as a serial port's buffer
would; as fast as possible the worker waits instead, so nothing is lost.
"""

from __future__ import annotations

import time

import numpy as np

from devices.errors import InvalidValueError
from devices.threaded_source import ThreadedSource
from devices.types import FrameBlock, SourceState


def generated_block(generator, counts: np.ndarray, first_frame: int, host_time_s: float) -> FrameBlock:
    """The frames a generator just made as a ``FrameBlock``: its device description, frame numbers
    as seq and device time, and its jaw gaps if it reports them (a ``TissueSimulator`` does)."""
    info = generator.info
    frames = first_frame + np.arange(counts.shape[0], dtype=np.int64)
    return FrameBlock(info, counts, (frames % 2**32).astype(np.uint32),
                      np.round(frames * (1e6 / info.sample_rate_hz)).astype(np.uint64),
                      np.full(counts.shape[0], float(host_time_s)),
                      generator.last_jaw_gaps_mm())


class SimulatedSource(ThreadedSource):
    """A ``FrameSource`` over a ``FrameGenerator``.

    ``max_frames``: stop by itself after that many frames (state STOPPED, reason
    "finished"); None runs until ``stop()``. ``host_time_s`` of every frame of a
    block is ``time.monotonic()`` when the block was handed over. At most
    ``queue_blocks`` blocks wait unread.
    """

    thread_name = "palpate-sim-source"

    def __init__(
        self,
        generator,
        realtime: bool = True,
        block_frames: int | None = None,
        *,
        max_frames: int | None = None,
        queue_blocks: int = 256,
    ) -> None:
        info = generator.info
        if block_frames is None:  # 10 ms blocks in real time (a moved grasp shows at once), else 100 ms
            block_frames = max(1, int(round(info.sample_rate_hz / (100.0 if realtime else 10.0))))
        if not (isinstance(block_frames, int) and block_frames >= 1):
            raise InvalidValueError(f"block_frames must be a positive integer, got {block_frames!r}")
        if max_frames is not None and not (isinstance(max_frames, int) and max_frames >= 0):
            raise InvalidValueError(f"max_frames must be a non-negative integer or None, got {max_frames!r}")
        if not (isinstance(queue_blocks, int) and queue_blocks >= 1):
            raise InvalidValueError(f"queue_blocks must be a positive integer, got {queue_blocks!r}")
        super().__init__(max_queued_frames=queue_blocks * block_frames, info=info)
        self._generator = generator
        self.realtime = bool(realtime)
        self.block_frames = block_frames
        self.max_frames = max_frames
        self._frame = 0

    @property
    def generator(self):
        return self._generator

    @property
    def finished(self) -> bool:
        """True once the worker has ended (finished, stopped or failed) and the queue is drained."""
        thread = self._thread
        return thread is not None and not thread.is_alive() and self._queue_empty

    def start(self) -> None:
        """Start the worker (no-op while it runs)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._set_state(SourceState.CONNECTING, "starting simulation")
        super().start()

    def set_position(self, x_mm: float, y_mm: float) -> None:
        """Move the simulated grasp (the generator must have ``set_position``)."""
        self._generator.set_position(x_mm, y_mm)

    def _failure_text(self) -> str:
        return "simulator failed"

    def _run(self) -> None:
        info = self._generator.info
        rate = info.sample_rate_hz
        t0 = time.monotonic()
        first = self._frame
        while not self._stopping.is_set():
            n = self.block_frames
            if self.max_frames is not None:
                n = min(n, self.max_frames - self._frame)
                if n <= 0:
                    self._set_state(SourceState.STOPPED, "finished")
                    return
            counts = np.asarray(self._generator.generate(n))
            if self.realtime and self._frame == first:
                # the clock starts with the first block: a generator slow to build its tables does
                # not make its first seconds of frames arrive at once, as no sensor would
                t0 = time.monotonic() - n / rate
            if self.realtime:
                due = t0 + (self._frame + n - first) / rate
                delay = due - time.monotonic()
                if delay > 0 and self._stopping.wait(delay):
                    return
            block = generated_block(self._generator, counts, self._frame, time.monotonic())
            self._frame += n
            # real time: a consumer that falls behind loses the oldest frames, as a port's buffer
            # would; as fast as possible: wait for it
            if not self._push(block, wait=not self.realtime):
                return
            self._set_state(SourceState.STREAMING, "simulating")
