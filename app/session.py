"""The window's model: one source, its pipeline, bounded history, and what to draw.

Qt-free (3D Slicer's Logic): the GUI thread calls ``poll()`` once per tick; it
drains the source, hands the block to the pipeline and keeps the newest
``TactileMap``. The pipeline computes; this only routes and remembers, with
history bounded by a time window.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from devices.types import (
    DeviceInfo,
    FrameBlock,
    FrameSource,
    SourceState,
    SourceStats,
    StateChange,
    StatusMessage,
)
from feedback.types import Alert, Cue, TactileMap


class PipelineLike(Protocol):
    """What the session needs of ``feedback.pipeline.Pipeline``."""

    device_mismatch: str | None
    hop_frames: int  # frames per map (the map rate is the sample rate over it)

    def process(self, block: FrameBlock) -> list[TactileMap]: ...

    def set_source_state(self, state: SourceState, t_s: float) -> TactileMap | None: ...

    def set_overforce_threshold(self, on_n: float) -> None: ...


class RecorderLike(Protocol):
    """What the session hands a recording: blocks, markers, alert edges (``backend.RecorderLink``)."""

    path: Path
    library_warning: str | None  # after stop: why the saved log is not in the library, if it is not

    def write(self, block: FrameBlock) -> None: ...

    def marker(self, text: str) -> None: ...

    def alert(self, alert: Alert) -> None: ...

    def source_log(self, changes: list[StateChange], statuses: list[StatusMessage]) -> None: ...

    def stop(self) -> object: ...


class PublisherLike(Protocol):
    """What the session hands a publication on LSL (``app.lsl_publish.LslPublisher``)."""

    def publish(self, block: FrameBlock | None, maps: list[TactileMap], map_rate_hz: float) -> None: ...

    def marker(self, text: str) -> None: ...

    def select(self, taxel: tuple[int, int] | None) -> None: ...

    def close(self) -> None: ...


PipelineFactory = Callable[[DeviceInfo], PipelineLike]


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


class Session:
    """Routes one source through its pipeline for the window."""

    def __init__(self, source: FrameSource, make_pipeline: PipelineFactory, *,
                 history_s: float = 10.0, label: str = "") -> None:
        self.source = source
        self.label = label
        self._make_pipeline = make_pipeline
        self.pipeline: PipelineLike | None = None
        self._pipeline_info: DeviceInfo | None = None
        self.latest: TactileMap | None = None
        self.history = History(history_s)
        self.selected: tuple[int, int] | None = None
        self.rates = Rates()
        self.alert_log: collections.deque[Alert] = collections.deque(maxlen=200)  # edges, newest last
        self.pending_cues: list[Cue] = []
        self.recorder: RecorderLike | None = None
        self.publisher: PublisherLike | None = None  # while publishing on LSL
        self._state = SourceState.CONNECTING
        self._last_arrival_s: float | None = None
        self._clock: tuple[float, float] | None = None  # (t_s, host time s) of the newest live map
        self._lost_reported_s = 0.0
        self._rate_t0 = time.monotonic()
        self._rate_frames = 0
        self._renders = 0
        self._started = False
        self.error: str = ""

    # life
    def start(self) -> None:
        if not self._started:
            self.source.start()
            self._started = True

    def stop(self) -> None:
        if self.recorder is not None:
            self.stop_recording()
        self.stop_publishing()
        if self._started:
            self.source.stop()
            self._started = False

    @property
    def running(self) -> bool:
        return self._started

    @property
    def state(self) -> SourceState:
        return self._state

    @property
    def stats(self) -> SourceStats:
        return self.source.stats

    @property
    def info(self) -> DeviceInfo | None:
        return self.source.info

    @property
    def live(self) -> bool:
        return (self._state.is_live and self.latest is not None and self.latest.live)

    # the tick
    def poll(self, timeout: float = 0.0) -> bool:
        """Drain the source once; True when there is something new to draw (a map or a state).

        ``timeout``: how long to wait for frames (0 for the window's tick; a
        headless loop waits so that it wakes when frames arrive).
        """
        state = self.source.state
        changed = False
        if state is SourceState.STOPPED and state is not self._state and self._started:
            # stopped on purpose (the end of a log): what arrived before the stop comes first
            changed = self._read(timeout)
            timeout = 0.0
        now = time.monotonic()
        if state is not self._state:
            self._state = state
            changed = True
            if self.pipeline is not None:
                self._take_state(state)
                self._lost_reported_s = now
        elif not state.is_live and self.pipeline is not None and now - self._lost_reported_s >= 1.0:
            # keep the pipeline's clock running while nothing arrives, so its repeating
            # sensor-lost cue repeats
            self._take_state(state)
            self._lost_reported_s = now
        if not self._started:
            return changed
        changes, statuses = self.source.state_changes(), self.source.status_messages()
        if self.recorder is not None and (changes or statuses):
            self.recorder.source_log(changes, statuses)  # a recorded outage replays as one
        changed = self._read(timeout) or changed
        now = time.monotonic()
        if now - self._rate_t0 >= 1.0:
            dt = now - self._rate_t0
            self.rates.source_fps = self._rate_frames / dt
            self.rates.render_fps = self._renders / dt
            self._rate_frames = 0
            self._renders = 0
            self._rate_t0 = now
        return changed

    def _read(self, timeout: float) -> bool:
        """Read what the source queued and run it through the pipeline; True on a new map."""
        block = self.source.read(timeout)
        if block is None or not len(block):
            return False
        self._ensure_pipeline(block.info)
        if self.recorder is not None:
            self._record(block)
        self._rate_frames += len(block)
        if self._take(self.pipeline.process(block), block):
            # a new map to draw: its newest frame arrived at this host time
            self._last_arrival_s = float(block.host_time_s[-1])
            return True
        return False

    def note_rendered(self) -> None:
        """The window shows the newest map (drawn, or the same picture already on screen): count it
        and measure arrival-to-pixels latency."""
        self._renders += 1
        if self._last_arrival_s is not None:
            lat = (time.monotonic() - self._last_arrival_s) * 1e3
            self.rates.latency_ms = lat
            self.rates.latencies_ms.append(lat)
            self._last_arrival_s = None

    def _ensure_pipeline(self, info: DeviceInfo) -> None:
        if self.pipeline is None or info != self._pipeline_info:
            self.pipeline = self._make_pipeline(info)
            self._pipeline_info = info
            self.history.clear()
            if self.selected is not None and not (
                    self.selected[0] < info.rows and self.selected[1] < info.cols):
                self.selected = None
            self._take_state(self._state)

    def _t_s_now(self) -> float:
        """The maps' clock now (s from the stream's first frame), extrapolated from the newest live map."""
        if self._clock is None:
            return 0.0
        t_s, t_host = self._clock
        return t_s + (time.monotonic() - t_host)

    def _take_state(self, state: SourceState) -> None:
        """Tell the pipeline the source's state at the maps' time now (t_s); keep its "no data" map."""
        m = self.pipeline.set_source_state(state, self._t_s_now())
        if m is not None:
            self._take([m])

    def _take(self, maps: list[TactileMap], block: FrameBlock | None = None) -> bool:
        """Keep the pipeline's maps (made from ``block``, or by a state change); True if any."""
        if self.publisher is not None and (maps or block is not None):
            self._publish(block, maps)
        if not maps:
            return False
        self.history.append(maps)
        for m in maps:
            self.pending_cues.extend(m.cues)
            for edge in m.edges:  # every raised and cleared edge, as the pipeline made it
                self.alert_log.append(edge)
                if self.recorder is not None:
                    self.recorder.alert(edge)
        self.latest = maps[-1]
        if self.latest.live:
            self._clock = (self.latest.t_s, time.monotonic())
        return True

    @property
    def active_alerts(self) -> list[Alert]:
        return list(self.latest.alerts) if self.latest is not None else []

    def take_cues(self) -> list[Cue]:
        cues, self.pending_cues = self.pending_cues, []
        return cues

    # selection
    def select(self, taxel: tuple[int, int] | None) -> None:
        info = self.info
        if taxel is not None and info is not None:
            r, c = taxel
            if not (0 <= r < info.rows and 0 <= c < info.cols):
                raise ValueError(f"taxel {taxel} is outside the {info.rows}x{info.cols} array")
        self.selected = None if taxel is None else (int(taxel[0]), int(taxel[1]))
        if self.publisher is not None:
            self.publisher.select(self.selected)

    # recording (the recorder is injected by the window's source factory)
    def start_recording(self, recorder: RecorderLike) -> None:
        if self.recorder is not None:
            raise ValueError("already recording: stop the current recording first")
        self.recorder = recorder

    def stop_recording(self):
        rec, self.recorder = self.recorder, None
        if rec is not None:
            rec.stop()
        return rec

    def add_marker(self, text: str) -> None:
        if self.recorder is None and self.publisher is None:
            raise ValueError("not recording: start a recording before adding a marker")
        if self.recorder is not None:
            self.recorder.marker(text or "marker")
        if self.publisher is not None:
            self.publisher.marker(text or "marker")

    # publishing on LSL (the publisher is made by the caller: app.lsl_publish.LslPublisher)
    def start_publishing(self, publisher: PublisherLike) -> None:
        if self.publisher is not None:
            raise ValueError("already publishing on LSL")
        publisher.select(self.selected)
        self.publisher = publisher

    def stop_publishing(self) -> None:
        pub, self.publisher = self.publisher, None
        if pub is not None:
            pub.close()

    def _publish(self, block: FrameBlock | None, maps: list[TactileMap]) -> None:
        info = block.info if block is not None else maps[0].info
        rate = info.sample_rate_hz / self.pipeline.hop_frames
        try:
            self.publisher.publish(block, maps, rate)
        except (OSError, RuntimeError, ValueError) as exc:
            self.error = f"publishing on LSL stopped: {exc}"
            self.stop_publishing()

    def _record(self, block: FrameBlock) -> None:
        try:
            self.recorder.write(block)
        except OSError as exc:
            self.error = f"recording stopped: {exc}"
            self.recorder = None
