"""``LslSource``: raw frames from a Lab Streaming Layer stream of type ``PVDF`` (``lsl:NAME``).

A sensor on another machine (or any program) publishes frames as described in
``devices/lsl_frames.py``; this source resolves the stream named NAME, reads the
device from its ``desc/palpate`` and delivers ``FrameBlock``s like every other
source. One worker thread owns the inlet. States:

- CONNECTING: no such stream found yet (resolving), or connected and no sample
  yet;
- STREAMING: samples are arriving;
- STALLED: the stream is there but sent nothing for ``stall_timeout_s`` (250 ms);
- DISCONNECTED: the outlet went away (liblsl reports the connection lost); the
  worker resolves the name again and reconnects (a reconnect) when it returns;
- STOPPED: after ``stop()``, or when the stream is refused (``error`` says why,
  in one line naming the stream: wrong type, no or bad ``desc/palpate``, a
  channel count, format or rate that does not match it).

Frame times: ``device_time_us`` is the sample's LSL timestamp on the sender's
clock (the outlet's capture time, in microseconds), ``lsl_time_s`` the same on
this machine's LSL clock (with liblsl's clock offset), ``host_time_s``
``time.monotonic()`` at arrival. ``seq`` counts samples from 0 per connection.
pylsl is imported when the source starts, so nothing else pays for it.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from devices.errors import DeviceError
from devices.lsl_frames import PVDF_TYPE, channel_count, device_from_stream_info
from devices.types import (
    DeviceInfo,
    FrameBlock,
    SourceState,
    SourceStats,
    StateChange,
    StateLog,
)

STALL_TIMEOUT_S = 0.25
PULL_TIMEOUT_S = 0.025
RESOLVE_POLL_S = 0.1
CLOCK_UPDATE_S = 5.0


class LslSource:
    """A ``FrameSource`` reading the LSL stream named ``name`` (type PVDF)."""

    def __init__(self, name: str, *, stall_timeout_s: float = STALL_TIMEOUT_S,
                 max_queued_frames: int = 16384, log_limit: int = 1000) -> None:
        if not name:
            raise DeviceError("lsl: needs the name of a stream (lsl:NAME)")
        self.name = str(name)
        self.stall_timeout_s = float(stall_timeout_s)
        self.max_queued_frames = int(max_queued_frames)
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._queue: collections.deque[FrameBlock] = collections.deque()
        self._queued = 0
        self._info: DeviceInfo | None = None
        self._state = SourceState.CONNECTING
        self._stats = SourceStats()
        self._states = StateLog(log_limit)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    # FrameSource
    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    @property
    def state(self) -> SourceState:
        return self._state

    @property
    def stats(self) -> SourceStats:
        with self._lock:
            return self._stats.snapshot()

    def start(self) -> None:
        if self._thread is not None:
            return
        try:
            import pylsl
            from pylsl.util import LostError, TimeoutError
        except ImportError as exc:  # pragma: no cover - pylsl is a dependency
            raise DeviceError(f"lsl:{self.name}: Lab Streaming Layer is not available ({exc})") from None
        self._lost, self._timeout = LostError, TimeoutError
        self._set_state(SourceState.CONNECTING, f"resolving LSL stream {self.name!r}")
        self._thread = threading.Thread(target=self._run, args=(pylsl,), daemon=True,
                                        name=f"lsl-source-{self.name}")
        self._thread.start()

    def read(self, timeout: float = 0.0) -> FrameBlock | None:
        with self._ready:
            if not self._queue and timeout > 0:
                self._ready.wait_for(lambda: bool(self._queue) or self._stop.is_set(), timeout)
            if not self._queue:
                return None
            first = self._queue.popleft()
            parts = [first]
            while self._queue and self._queue[0].info == first.info:
                parts.append(self._queue.popleft())
            self._queued -= sum(len(p) for p in parts)
        return parts[0] if len(parts) == 1 else FrameBlock.concatenate(parts)

    def stop(self) -> None:
        self._stop.set()
        with self._ready:
            self._ready.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(3.0)
        if self._state is not SourceState.STOPPED:
            self._set_state(SourceState.STOPPED, "stopped")

    def state_changes(self) -> list[StateChange]:
        """State transitions since the last call, oldest first (drained)."""
        with self._lock:
            out = list(self._states.changes)
            self._states.changes.clear()
        return out

    def status_messages(self) -> list:
        return []

    # worker
    def _set_state(self, state: SourceState, reason: str = "") -> None:
        with self._lock:
            if state is self._state and self._states.changes and reason == self._states.changes[-1].reason:
                return
            self._state = state
            self._states.append(StateChange(state, time.monotonic(), reason))

    def _run(self, pylsl) -> None:
        try:
            self._work(pylsl)
        except Exception as exc:  # noqa: BLE001 - a worker that dies must say why, in one line
            if self.error is None:
                self.error = f"LSL stream {self.name!r}: {' '.join(str(exc).split()) or type(exc).__name__}"
            self._set_state(SourceState.STOPPED, self.error)

    def _work(self, pylsl) -> None:
        connections = 0
        # a background resolver: a blocking resolve right after a lost stream takes seconds
        resolver = pylsl.ContinuousResolver(prop="name", value=self.name, forget_after=1.0)
        self._gone: set[str] = set()  # uids of outlets that went away (the resolver remembers them)
        while not self._stop.is_set():
            try:
                inlet, info = self._connect(pylsl, resolver)
            except DeviceError as exc:
                self.error = str(exc)
                raise
            if inlet is None:
                continue
            if connections:
                with self._lock:
                    self._stats.reconnects += 1
            connections += 1
            self._info = info
            inlet_uid = self._uid
            self._stream(pylsl, inlet, info)
            # DISCONNECTED until the outlet is back; the dead inlet goes first (alive, it holds
            # up the next resolve by seconds)
            self._gone.add(inlet_uid)
            inlet.close_stream()
            del inlet

    def _connect(self, pylsl, resolver):
        """An open inlet and the device it describes, or (None, None) if the stream is not there."""
        found = [s for s in resolver.results() if s.uid() not in self._gone]
        if not found:
            self._stop.wait(RESOLVE_POLL_S)
            return None, None
        pvdf = [s for s in found if s.type() == PVDF_TYPE]
        if not pvdf:
            raise DeviceError(f"LSL stream {self.name!r}: type {found[0].type()!r}, "
                              f"expected {PVDF_TYPE!r}")
        self._uid = pvdf[0].uid()
        inlet = pylsl.StreamInlet(pvdf[0], max_buflen=30, recover=False)
        try:
            full = inlet.info(timeout=5.0)
            info = device_from_stream_info(full)
            inlet.time_correction(timeout=5.0)  # before open_stream: see shared LAB.md
            inlet.open_stream(timeout=5.0)
        except (self._timeout, self._lost):
            return None, None
        return inlet, info

    def _stream(self, pylsl, inlet, info: DeviceInfo) -> None:
        """Pull until the outlet goes away or ``stop()``."""
        width = channel_count(info)
        chunk = max(int(info.sample_rate_hz * 0.1), 16)
        buf = np.empty((chunk, width), dtype=np.int16)
        stamps = np.empty(chunk, dtype=np.float64)
        seq = 0
        last_data = time.monotonic()
        offset_s = inlet.time_correction(timeout=1.0)
        offset_at = last_data
        self._set_state(SourceState.CONNECTING, f"connected to LSL stream {self.name!r}")
        while not self._stop.is_set():
            try:
                _, ts = inlet.pull_chunk(timeout=PULL_TIMEOUT_S, max_samples=chunk,
                                         dest_obj=buf, min_samples=1, as_numpy=True)
            except self._lost:
                self._set_state(SourceState.DISCONNECTED, f"LSL stream {self.name!r} went away")
                return
            now = time.monotonic()
            n = len(ts)
            if n == 0:
                if now - last_data > self.stall_timeout_s and self._state is SourceState.STREAMING:
                    self._set_state(SourceState.STALLED,
                                    f"no samples for {self.stall_timeout_s * 1e3:.0f} ms")
                continue
            if now - offset_at > CLOCK_UPDATE_S:
                try:
                    offset_s = inlet.time_correction(timeout=0.0)
                except self._timeout:
                    pass
                offset_at = now
            stamps[:n] = ts
            last_data = now
            block = FrameBlock(
                info, buf[:n].reshape(n, info.rows, info.cols, 2).copy(),
                np.arange(seq, seq + n, dtype=np.uint64).astype(np.uint32),
                np.round(np.maximum(stamps[:n], 0.0) * 1e6).astype(np.uint64),
                np.full(n, now))
            seq += n
            self._deliver(block, stamps[:n] + offset_s)
            if self._state is not SourceState.STREAMING:
                self._set_state(SourceState.STREAMING, f"samples from LSL stream {self.name!r}")

    def _deliver(self, block: FrameBlock, lsl_time_s: np.ndarray) -> None:
        del lsl_time_s  # TODO(lsl): kept in the log once its frame format has the field
        with self._ready:
            self._stats.frames += len(block)
            self._queue.append(block)
            self._queued += len(block)
            while self._queued > self.max_queued_frames and len(self._queue) > 1:
                old = self._queue.popleft()
                self._queued -= len(old)
                self._stats.dropped += len(old)
            self._ready.notify_all()
