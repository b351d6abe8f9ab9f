"""``SimulatedSource``: any ``FrameGenerator`` (usually a ``TissueSimulator``) as a ``FrameSource``.

A worker thread asks the generator for blocks of ``block_frames`` and hands them
over through a bounded queue, paced in real time (each block is released when
its last frame would have been sampled) or as fast as the consumer takes them.
In real time a consumer that falls behind loses the oldest blocks (counted in
``stats.dropped``; the sequence numbers show the gap), as a serial port's buffer
would; as fast as possible the worker waits instead, so nothing is lost.
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from devices.errors import InvalidValueError
from devices.types import DeviceInfo, FrameBlock, SourceState, SourceStats, StateChange, StateLog


class SimulatedSource:
    """A ``FrameSource`` over a ``FrameGenerator``.

    ``max_frames``: stop by itself after that many frames (state STOPPED, reason
    "finished"); None runs until ``stop()``. ``host_time_s`` of every frame of a
    block is ``time.monotonic()`` when the block was handed over.
    """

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
        self._generator = generator
        self._info: DeviceInfo = info
        self.realtime = bool(realtime)
        self.block_frames = block_frames
        self.max_frames = max_frames
        self._queue: queue.Queue[FrameBlock] = queue.Queue(maxsize=queue_blocks)
        self._lock = threading.Lock()
        self._stats = SourceStats()
        self._state = SourceState.STOPPED
        self._log = StateLog()  # drained by state_changes()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame = 0
        self.error: BaseException | None = None

    # --- FrameSource ----------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def state(self) -> SourceState:
        with self._lock:
            return self._state

    @property
    def stats(self) -> SourceStats:
        with self._lock:
            return self._stats.snapshot()

    def state_changes(self) -> list[StateChange]:
        """State transitions since the last call, oldest first (bounded log, drained), as SerialSource."""
        with self._lock:
            out = list(self._log.changes)
            self._log.changes.clear()
        return out

    def status_messages(self) -> list:
        """STATUS packets since the last call: a simulation sends none (as SerialSource's API)."""
        return []

    @property
    def generator(self):
        return self._generator

    @property
    def finished(self) -> bool:
        """True once the worker has ended (finished, stopped or failed) and the queue is drained."""
        thread = self._thread
        return thread is not None and not thread.is_alive() and self._queue.empty()

    def start(self) -> None:
        """Start the worker (no-op while it runs)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._set_state(SourceState.CONNECTING, "starting simulation")
        self._thread = threading.Thread(target=self._run, name="palpate-sim-source", daemon=True)
        self._thread.start()

    def read(self, timeout: float = 0.0) -> FrameBlock | None:
        """All blocks that arrived since the last read, as one block; None if none within ``timeout``."""
        blocks: list[FrameBlock] = []
        try:
            if timeout and timeout > 0 and not self.finished:
                blocks.append(self._queue.get(timeout=timeout))
            else:
                blocks.append(self._queue.get_nowait())
        except queue.Empty:
            return None
        while True:
            try:
                blocks.append(self._queue.get_nowait())
            except queue.Empty:
                break
        return blocks[0] if len(blocks) == 1 else FrameBlock.concatenate(blocks)

    def stop(self) -> None:
        """Stop the worker and wait for it; idempotent. Blocks still queued can be read."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        with self._lock:
            ended = self._state in (SourceState.STOPPED, SourceState.DISCONNECTED)
        if not ended:
            self._set_state(SourceState.STOPPED, "stopped")

    # --- conveniences for training mode ------------------------------------------------

    def set_position(self, x_mm: float, y_mm: float) -> None:
        """Move the simulated grasp (the generator must have ``set_position``)."""
        self._generator.set_position(x_mm, y_mm)

    def __enter__(self) -> SimulatedSource:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- the worker ----------------------------------------------------------------------

    def _set_state(self, state: SourceState, reason: str = "") -> None:
        with self._lock:
            if state is self._state:
                return
            self._state = state
            self._log.append(StateChange(state, time.monotonic(), reason))

    def _run(self) -> None:
        rate = self._info.sample_rate_hz
        t0 = time.monotonic()
        first = self._frame
        try:
            while not self._stop.is_set():
                n = self.block_frames
                if self.max_frames is not None:
                    n = min(n, self.max_frames - self._frame)
                    if n <= 0:
                        self._set_state(SourceState.STOPPED, "finished")
                        return
                counts = np.asarray(self._generator.generate(n))
                if self.realtime:
                    due = t0 + (self._frame + n - first) / rate
                    delay = due - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        return
                frames = self._frame + np.arange(n, dtype=np.int64)
                block = FrameBlock(
                    self._info,
                    counts,
                    (frames % 2**32).astype(np.uint32),
                    np.round(frames * (1e6 / rate)).astype(np.uint64),
                    np.full(n, time.monotonic()),
                )
                self._frame += n
                if not self._hand_over(block):
                    return
                with self._lock:
                    self._stats.frames += n
                self._set_state(SourceState.STREAMING, "simulating")
        except Exception as exc:  # the generator failed: say so, never look live
            self.error = exc
            self._set_state(SourceState.DISCONNECTED, f"simulator failed: {exc}")

    def _hand_over(self, block: FrameBlock) -> bool:
        """Queue a block; real time drops the oldest when full, otherwise waits. False if stopped."""
        if self.realtime:
            while True:
                try:
                    self._queue.put_nowait(block)
                    return True
                except queue.Full:
                    try:
                        old = self._queue.get_nowait()
                    except queue.Empty:
                        continue
                    with self._lock:
                        self._stats.dropped += len(old)
        while not self._stop.is_set():
            try:
                self._queue.put(block, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False
