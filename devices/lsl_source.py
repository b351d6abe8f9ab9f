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
- STOPPED: after ``stop()``.

A stream it cannot take (wrong type, no or bad ``desc/palpate``, a channel
count, format or rate that does not match it) ends the worker: ``error`` is a
``DeviceError`` whose text is one line naming the stream, and the state stays
DISCONNECTED (``ThreadedSource``'s rule for a failed worker).

Another program's stream, with no ``desc/palpate``, is read with a device
file's description (``described``, and ``layout``: where each channel's value
goes and how it becomes counts, its ``[wire]`` section's ``order``,
``films_layout``, ``scale`` and ``offset``): any numeric channel format and
type; a sample whose values are not finite or do not fit int16 as counts is
rejected and counted corrupt.

Frame times: ``device_time_us`` is the sample's LSL timestamp on the sender's
clock (the outlet's capture time, in microseconds), ``host_time_s``
``time.monotonic()`` at arrival, and ``lsl_time_s`` the same timestamp on this
host's LSL clock (``pylsl.local_clock()``: the sender's stamp plus the inlet's
clock offset), the clock LabRecorder aligns other streams on; a log keeps all
three (docs/recording.md). The offset is LSL's own time correction, taken when
the inlet connects and again every ``TIME_CORRECTION_REFRESH_S`` of the stream
(liblsl re-estimates it in the background; taking it again costs nothing), so
two clocks that drift apart over hours stay aligned to LSL's own precision. ``seq`` counts
samples from 0 per connection.
pylsl is imported when the source starts, so nothing else pays for it.
"""

from __future__ import annotations

import time

import numpy as np

from devices.decoders.base import ValueLayout
from devices.errors import DeviceError
from devices.lsl_frames import (
    PVDF_TYPE,
    channel_count,
    device_from_stream_info,
    jaw_channel_count,
    jaw_gaps_mm,
)
from devices.threaded_source import ThreadedSource
from devices.types import DeviceInfo, FrameBlock, SourceState

STALL_TIMEOUT_S = 0.25
PULL_TIMEOUT_S = 0.025
RESOLVE_POLL_S = 0.1
INFO_TIMEOUT_S = 5.0
SKIP_SILENT_S = 1.0
TIME_CORRECTION_REFRESH_S = 2.0  # seconds of stream between two readings of LSL's time correction


class LslSource(ThreadedSource):
    """A ``FrameSource`` reading the LSL stream named ``name`` (type PVDF)."""

    checks_silence = True

    def __init__(self, name: str, *, described: DeviceInfo | None = None, layout: ValueLayout | None = None,
                 stall_timeout_s: float = STALL_TIMEOUT_S, max_queued_frames: int = 16384,
                 log_limit: int = 1000) -> None:
        if not name:
            raise DeviceError("lsl: needs the name of a stream (lsl:NAME)")
        super().__init__(max_queued_frames=max_queued_frames, log_limit=log_limit)
        self.name = str(name)
        self.described = described
        self.layout = layout if layout is not None or described is None else ValueLayout(
            described.rows, described.cols, described.films)
        self.thread_name = f"lsl-source-{self.name}"
        self.stall_timeout_s = float(stall_timeout_s)
        # outlets not to try (uid -> until when, monotonic): gone for good, or not answering
        self._skip: dict[str, float] = {}
        self._uid = ""
        self._clock_offset_s = 0.0  # the open inlet's time correction
        self._corrected_at_s: float | None = None  # the sender's stamp when it was last taken
        self.time_corrections = 0  # how often it was taken (each connection, then every refresh)

    def start(self) -> None:
        try:
            import pylsl  # noqa: F401 - checked here, so a missing library is one line at start
        except ImportError as exc:  # pragma: no cover - pylsl is a dependency
            raise DeviceError(f"lsl:{self.name}: Lab Streaming Layer is not available ({exc})") from None
        if self._thread is None or not self._thread.is_alive():
            self._set_state(SourceState.CONNECTING, f"resolving LSL stream {self.name!r}")
        super().start()

    def _failure_text(self) -> str:
        return "stream refused"

    # worker
    def _run(self) -> None:
        import pylsl
        from pylsl.util import LostError, TimeoutError

        self._lost, self._timeout = LostError, TimeoutError
        connections = 0
        # a background resolver: a blocking resolve right after a lost stream takes seconds
        resolver = pylsl.ContinuousResolver(prop="name", value=self.name, forget_after=1.0)
        while not self._stopping.is_set():
            inlet, info, jaw = self._connect(pylsl, resolver)
            if inlet is None:
                continue
            if connections:
                with self._lock:
                    self._stats.reconnects += 1
            connections += 1
            self._new_epoch()
            self._describe(info)
            inlet_uid = self._uid
            self._stream(inlet, info, jaw)
            # DISCONNECTED until the outlet is back; the dead inlet goes first
            self._skip[inlet_uid] = float("inf")  # the resolver remembers it for a while
            inlet.close_stream()
            del inlet

    def _connect(self, pylsl, resolver):
        """An open inlet, the device it describes and its jaw-gap channels (0 or 2), or (None, None, 0)
        if the stream is not there."""
        now = time.monotonic()
        found = [s for s in resolver.results() if self._skip.get(s.uid(), 0.0) <= now]
        if not found:
            self._stopping.wait(RESOLVE_POLL_S)
            return None, None, 0
        pvdf = [s for s in found if s.type() == PVDF_TYPE or self.described is not None]
        if not pvdf:
            raise DeviceError(f"LSL stream {self.name!r}: type {found[0].type()!r}, "
                              f"expected {PVDF_TYPE!r}")
        self._uid = pvdf[0].uid()
        inlet = pylsl.StreamInlet(pvdf[0], max_buflen=30, recover=False)
        try:
            full = inlet.info(timeout=INFO_TIMEOUT_S)
            info = device_from_stream_info(full, self.described)
            jaw = 0 if self.described is not None else jaw_channel_count(full)
            # sender's clock -> ours; before open_stream (a first estimate after it, which takes
            # milliseconds, made samples queue up)
            self._clock_offset_s = float(inlet.time_correction(timeout=5.0))
            self.time_corrections += 1
            self._corrected_at_s = None
            inlet.open_stream(timeout=5.0)
        except (self._timeout, self._lost):
            # no answer from it: gone since it was resolved, or busy; try others first
            self._skip[self._uid] = time.monotonic() + SKIP_SILENT_S
            return None, None, 0
        return inlet, info, jaw

    def _refresh_time_correction(self, inlet, newest_stamp_s: float) -> None:
        """Take LSL's time correction again once ``TIME_CORRECTION_REFRESH_S`` of stream has passed
        (counted on the sender's stamps, so it follows the stream, not this thread's pace)."""
        if self._corrected_at_s is None:
            self._corrected_at_s = newest_stamp_s
            return
        if newest_stamp_s - self._corrected_at_s < TIME_CORRECTION_REFRESH_S:
            return
        self._corrected_at_s = newest_stamp_s
        try:
            self._clock_offset_s = float(inlet.time_correction(timeout=0.1))
            self.time_corrections += 1
        except (self._timeout, self._lost):  # no new estimate in time: the last one holds (a lost
            pass                                 # stream is seen by the next pull)

    def _stream(self, inlet, info: DeviceInfo, jaw: int = 0) -> None:
        """Pull until the outlet goes away or ``stop()``; ``jaw``: jaw-gap channels after the films'."""
        films = channel_count(info)
        width = films + jaw
        chunk = max(int(info.sample_rate_hz * 0.1), 16)
        dtype = np.int16 if self.described is None else inlet.np_dtype  # another program's: any number format
        buf = np.empty((chunk, width), dtype=dtype)
        stamps = np.empty(chunk, dtype=np.float64)
        seq = 0
        last_data = time.monotonic()
        self._set_state(SourceState.CONNECTING, f"connected to LSL stream {self.name!r}")
        while not self._stopping.is_set():
            try:
                _, ts = inlet.pull_chunk(timeout=PULL_TIMEOUT_S, max_samples=chunk,
                                         dest_obj=buf, min_samples=1, as_numpy=True)
            except self._lost:
                self._set_state(SourceState.DISCONNECTED, f"LSL stream {self.name!r} went away")
                return
            now = time.monotonic()
            n = len(ts)
            if n == 0:
                if now - last_data > self.stall_timeout_s and self.state is SourceState.STREAMING:
                    self._set_state(SourceState.STALLED,
                                    f"no samples for {self.stall_timeout_s * 1e3:.0f} ms")
                continue
            stamps[:n] = ts
            last_data = now
            self._refresh_time_correction(inlet, float(stamps[n - 1]))
            counts, keep = self._counts(buf[:n, :films], info)
            kept = slice(None) if keep is None else keep
            seqs = np.arange(seq, seq + n, dtype=np.uint64)[kept].astype(np.uint32)
            seq += n
            if len(counts):
                gaps = jaw_gaps_mm(buf[:n, films:]) if jaw else None
                block = FrameBlock(info, counts, seqs, np.round(np.maximum(stamps[:n], 0.0) * 1e6).astype(np.uint64)[kept],
                                   np.full(len(counts), now), jaw_gap_mm=None if gaps is None else gaps[kept],
                                   lsl_time_s=(stamps[:n] + self._clock_offset_s)[kept])
                self._push(block)  # a live stream cannot wait: the oldest frames go, counted
            if self.state is not SourceState.STREAMING:
                self._set_state(SourceState.STREAMING, f"samples from LSL stream {self.name!r}")

    def _counts(self, samples: np.ndarray, info: DeviceInfo) -> tuple[np.ndarray, np.ndarray | None]:
        """A chunk's samples as int16 counts ``(k, rows, cols, films)``, and which of the ``n`` were kept
        (None: all): a Palpate stream's are counts already; another program's go through the layout."""
        n = samples.shape[0]
        if self.described is None:
            return samples.reshape(n, info.rows, info.cols, info.films).copy(), None
        values = samples.astype(np.float64)
        keep = np.array([self.layout.problem(v) is None for v in values], dtype=bool)
        if not keep.all():
            with self._lock:
                self._stats.corrupt += int(n - keep.sum())
        return self.layout.counts(values[keep]), keep
