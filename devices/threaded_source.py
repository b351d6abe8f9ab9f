"""``ThreadedSource``: what every frame source with its own worker thread shares.

A source subclasses it and writes one method, ``_run()``, the worker's body: it
reads its device (a port, a generator, a log, a network inlet), calls
``_describe(info)`` when the device describes itself, ``_push(block)`` for
frames, ``_push_status(message)`` for STATUS packets and ``_set_state(state,
reason)`` for its life, and returns when ``_stopping`` is set. The base keeps,
under one lock:

- ``info``, ``state`` and ``stats`` (a snapshot), readable from any thread;
- a bounded log of state changes and one of STATUS messages, drained by
  ``state_changes()`` and ``status_messages()``;
- a queue of blocks bounded by ``max_queued_frames`` (and ``max_queued_bytes``
  of counts, so a 64 x 64 array does not queue 16 s of frames): when the consumer falls
  behind, ``_push`` discards the oldest frames and counts them in
  ``stats.dropped`` (a live device cannot wait), or with ``wait=True`` blocks
  the worker until there is room (a generator or a log can);
- ``read(timeout)``: every block queued since the last read, as one block of a
  single device and connection (``epoch``: bumped by ``_new_epoch()`` on a new
  connection or a new HELLO, so blocks of two streams are never merged);
- silent zeros (``devices.silence``), for a source of live hardware
  (``checks_silence``): frames of all zeros counted in ``stats.zero_frames``,
  the channels stuck at one value listed by ``stuck_channels()``;
- ``start()`` (runs ``_run`` on a daemon thread; an exception there sets
  ``error`` and the state DISCONNECTED, never a dead worker that looks alive)
  and ``stop()`` (sets ``_stopping``, calls ``_interrupt()`` so a worker blocked
  in I/O wakes, joins, and ends in STOPPED; a failed worker stays DISCONNECTED).
"""

from __future__ import annotations

import collections
import threading
import time

from devices.errors import InvalidValueError
from devices.silence import SilenceCheck, stuck_after_frames
from devices.types import (
    DeviceInfo,
    FrameBlock,
    SourceState,
    SourceStats,
    StateChange,
    StateLog,
    StatusMessage,
)

DEFAULT_LOG_LIMIT = 1000
DEFAULT_MAX_QUEUED_BYTES = 64 << 20  # 16 s of 16 x 8 at 1 kHz is 8 MB; 64 x 64 fills it in 4 s
JOIN_TIMEOUT_S = 5.0


class ThreadedSource:
    """Base of ``SerialSource``, ``SimulatedSource``, ``ReplaySource`` (see the module docstring)."""

    thread_name = "frame source"
    stopped_reason = "stopped"
    checks_silence = False  # a live device's frames are checked for silent zeros (devices.silence)

    def __init__(self, *, max_queued_frames: int, info: DeviceInfo | None = None,
                 log_limit: int = DEFAULT_LOG_LIMIT,
                 max_queued_bytes: int = DEFAULT_MAX_QUEUED_BYTES) -> None:
        if not (isinstance(max_queued_frames, int) and max_queued_frames >= 1):
            raise InvalidValueError(f"max_queued_frames must be at least 1, got {max_queued_frames!r}")
        if not (isinstance(max_queued_bytes, int) and max_queued_bytes >= 1):
            raise InvalidValueError(f"max_queued_bytes must be at least 1, got {max_queued_bytes!r}")
        self._max_queued_bytes = max_queued_bytes
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # frames queued, room made, or stopping
        self._queue: collections.deque[tuple[int, FrameBlock]] = collections.deque()
        self._queued_frames = 0
        self._max_queued_frames = max_queued_frames
        self._epoch = 0
        self._info = info
        self._state = SourceState.STOPPED
        self._stats = SourceStats()
        self._changes = StateLog(limit=log_limit)
        self._statuses: collections.deque[StatusMessage] = collections.deque(maxlen=log_limit)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._silence: SilenceCheck | None = None
        self.error: BaseException | None = None  # what ended the worker, if anything did

    # ---------------------------------------------------------------- FrameSource

    @property
    def info(self) -> DeviceInfo | None:
        with self._lock:
            return self._info

    @property
    def state(self) -> SourceState:
        with self._lock:
            return self._state

    @property
    def stats(self) -> SourceStats:
        with self._lock:
            return self._stats.snapshot()

    def start(self) -> None:
        """Run the worker (no-op while it runs)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stopping.clear()
        self._thread = threading.Thread(target=self._worker, name=self.thread_name, daemon=True)
        self._thread.start()

    def read(self, timeout: float = 0.0) -> FrameBlock | None:
        """Frames queued since the last read, one device and connection at a time; None if none in time."""
        deadline = time.monotonic() + max(0.0, timeout)
        with self._changed:
            while not self._queue:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._may_deliver():
                    return None
                self._changed.wait(remaining)
            epoch, first = self._queue.popleft()
            blocks = [first]
            while self._queue and self._queue[0][0] == epoch:
                blocks.append(self._queue.popleft()[1])
            self._queued_frames -= sum(len(b) for b in blocks)
            self._changed.notify_all()  # room for a worker that waits
        return blocks[0] if len(blocks) == 1 else FrameBlock.concatenate(blocks)

    def stop(self) -> None:
        """Stop the worker and wait for it; idempotent. Blocks still queued can be read."""
        self._stopping.set()
        with self._changed:
            self._changed.notify_all()
        self._interrupt()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(JOIN_TIMEOUT_S)
        with self._lock:
            if not (self.error is not None and self._state is SourceState.DISCONNECTED):
                self._set_state_locked(SourceState.STOPPED, self.stopped_reason)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---------------------------------------------------------------- drained logs

    def state_changes(self) -> list[StateChange]:
        """State transitions since the last call, oldest first (bounded log, drained)."""
        with self._lock:
            out = list(self._changes.changes)
            self._changes.changes.clear()
        return out

    def status_messages(self) -> list[StatusMessage]:
        """STATUS packets since the last call, oldest first (bounded log, drained)."""
        with self._lock:
            out = list(self._statuses)
            self._statuses.clear()
        return out

    # ---------------------------------------------------------------- for the worker

    def _run(self) -> None:
        """The worker's body: read the device until ``_stopping`` is set."""
        raise NotImplementedError

    def _interrupt(self) -> None:
        """Wake a worker blocked in I/O (called by ``stop``); nothing by default."""

    def _may_deliver(self) -> bool:
        """False once the worker has ended: nothing more can arrive, ``read`` need not wait."""
        thread = self._thread
        return thread is None or thread.is_alive()

    def _worker(self) -> None:
        try:
            self._run()
        except Exception as exc:  # noqa: BLE001 - never leave a dead worker looking alive
            self.error = exc
            self._set_state(SourceState.DISCONNECTED, f"{self._failure_text()}: {short_reason(exc)}")
        finally:
            with self._changed:
                self._changed.notify_all()

    def _failure_text(self) -> str:
        return "worker failed"

    def _set_state(self, state: SourceState, reason: str = "") -> None:
        with self._lock:
            self._set_state_locked(state, reason)

    def _set_state_locked(self, state: SourceState, reason: str = "") -> None:
        if state is self._state:
            return
        self._state = state
        self._changes.append(StateChange(state, time.monotonic(), reason))

    def _describe(self, info: DeviceInfo | None) -> None:
        """The device described itself (None: not yet, e.g. after a reconnect)."""
        with self._lock:
            self._info = info

    def _new_epoch(self) -> None:
        """Frames pushed from now on belong to a new stream (never merged with queued ones)."""
        with self._lock:
            self._epoch += 1

    def _push(self, block: FrameBlock, *, wait: bool = False) -> bool:
        """Queue a block. Over the bound: drop the oldest frames (counted), or with ``wait`` wait for
        room. False only when ``wait`` gave up because the source is stopping."""
        with self._changed:
            if wait:
                while (self._queued_frames and self._queued_frames + len(block) > self._max_queued_frames
                       and not self._stopping.is_set()):
                    self._changed.wait(0.05)
                if self._stopping.is_set():
                    return False
            self._push_locked(block)
        return True

    def stuck_channels(self) -> list[tuple[int, int, int]]:
        """(row, col, film) of each channel whose value has not changed for a while (``devices.silence``)."""
        with self._lock:
            return [] if self._silence is None else [tuple(int(x) for x in c) for c in self._silence.stuck()]

    def _push_locked(self, block: FrameBlock) -> None:
        if self.checks_silence and len(block):
            if self._silence is None:
                self._silence = SilenceCheck(stuck_after_frames(block.info.sample_rate_hz))
            self._stats.zero_frames += self._silence.add(block.counts)
        self._queue.append((self._epoch, block))
        self._queued_frames += len(block)
        self._stats.frames += len(block)
        frame_bytes = max(block.counts[0].nbytes, 1) if len(block) else 1
        max_frames = min(self._max_queued_frames, max(self._max_queued_bytes // frame_bytes, 1))
        excess = self._queued_frames - max_frames
        while excess > 0:  # the consumer fell behind: lose the oldest frames, count them
            epoch, old = self._queue[0]
            if len(old) <= excess:
                self._queue.popleft()
                lost = len(old)
            else:
                self._queue[0] = (epoch, old.slice(excess, len(old)))
                lost = excess
            self._queued_frames -= lost
            self._stats.dropped += lost
            excess -= lost
        self._changed.notify_all()

    def _push_status(self, message: StatusMessage) -> None:
        with self._lock:
            self._statuses.append(message)

    @property
    def _queue_empty(self) -> bool:
        with self._lock:
            return not self._queue


def short_reason(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
