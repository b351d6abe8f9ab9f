"""One source, its pipeline, its recording and its LSL outlets: the loop every front end runs.

Qt-free (3D Slicer's Logic). The window calls ``poll()`` once per GUI tick;
``record`` and ``stream`` run the same ``Session`` headless (``app.headless``).
A poll drains the source, hands every block to the recording (if any), then to
the pipeline, keeps the newest ``TactileMap`` and hands the frames and maps to
the publisher (if any); the source's state changes and STATUS packets, the
pipeline's alert edges, markers and setting changes reach the recording from
here and nowhere else. ``stop()`` stops the source first and runs what it had
delivered through the same path, so a log ends with the last frame that arrived.
The pipeline computes; this only routes and remembers, with history bounded by
a time window.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from app.history import History, Rates
from app.sensor_watch import (
    CALIBRATION_EVENT,
    HEALTH_EVENT,
    SensorWatch,
    health_text,
    measured_at,
)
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
    equilibration_note: str | None  # the calibration's equilibration applied, or why not
    tares: tuple[int, int]  # (tares, those that re-read the ADC offsets) so far
    equilibrated: bool  # the calibration's equilibration is applied to these frames

    def process(self, block: FrameBlock) -> list[TactileMap]: ...

    def set_source_state(self, state: SourceState, t_s: float, reason: str = "") -> TactileMap | None: ...

    def set_overforce_threshold(self, on_n: float) -> None: ...


class RecorderLike(Protocol):
    """What the session hands a recording (``app.recording.SessionRecording``)."""

    path: Path
    library_warning: str | None  # after stop: why the saved log is not in the library, if it is not

    def write(self, block: FrameBlock) -> None: ...

    def marker(self, text: str, **data) -> None: ...

    def alert(self, alert: Alert) -> None: ...

    def setting(self, key: str, value, text: str) -> None: ...

    def event(self, kind: str, text: str, **data) -> None: ...

    def continues(self, previous: dict) -> None: ...

    def source_log(self, changes: list[StateChange], statuses: list[StatusMessage]) -> None: ...

    def poses(self, poses: list, source: str) -> None: ...

    def stop(self, reason: str = "stopped") -> object: ...


class PublisherLike(Protocol):
    """What the session hands a publication on LSL (``app.lsl_publish.LslPublisher``)."""

    def publish(self, block: FrameBlock | None, maps: list[TactileMap], map_rate_hz: float) -> None: ...

    def marker(self, text: str, **data) -> None: ...

    def event(self, payload: dict) -> None: ...

    def select(self, taxel: tuple[int, int] | None) -> None: ...

    def close(self) -> None: ...


PipelineFactory = Callable[[DeviceInfo], PipelineLike]
MAX_PENDING_CUES = 64  # cues nobody takes (record, stream: no audio) are kept this many, the newest
NO_FRAMES_ALARM_S = 10.0  # a source that has delivered nothing for this long is an alarm, not "connecting"


class Session:
    """Routes one source through its pipeline, its recording and its outlets (module docstring).

    ``files`` (``sim.pipeline_files.PipelineFiles``) are the device file and calibration
    ``make_pipeline`` reads with: what a recording of this session embeds.
    """

    def __init__(self, source: FrameSource, make_pipeline: PipelineFactory, *,
                 history_s: float = 10.0, label: str = "", files=None,
                 no_frames_alarm_s: float | None = None) -> None:
        self.source = source
        self.label = label
        self.files = files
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
        self._started_at_s = 0.0
        self.error: str = ""  # one line for the person (a recording or publication that stopped)
        self.pipeline_error: str | None = None  # the pipeline refused the device (frames still recorded)
        self.state_reason = ""  # the reason of the source's newest state change
        self.frames_read = 0  # frames handed on (to the recording, the pipeline and the outlets)
        self.first_frame_at_s: float | None = None  # monotonic time the first frame was read
        self.no_frames_alarm_s = float(NO_FRAMES_ALARM_S if no_frames_alarm_s is None else no_frames_alarm_s)
        self.last_recording = None  # the result of the newest recording stopped (its log's fate)
        self._recording_ended: dict | None = None  # where the previous recording of this session ended
        self.settings: dict = {}  # the settings that shape what is recorded, as the front end set them
        self.until_s: float | None = None  # frames that arrive after this host time are not read
        self.frames_after_end = 0  # frames the source delivered after ``until_s`` (not recorded)
        self.alerts_raised = 0  # alert edges the pipeline made, raised and cleared
        self.alerts_cleared = 0
        self.sensor = SensorWatch(files)  # the calibration checked, gains that moved, the log's health record
        self._sensor_events: list[tuple[str, str, dict]] = []  # (kind, text, data) of the warnings so far
        self.pose_feed = None  # an app.pose_feed.PoseFeed: the tool's pose source, if any
        self.on_pose_status: Callable[[str], None] | None = None  # each silence and return of it

    # life
    def start(self) -> None:
        if not self._started:
            self._started_at_s = time.monotonic()
            self.source.start()
            if self.pose_feed is not None:
                self.pose_feed.start()
            self._started = True

    def stop(self, reason: str = "stopped") -> None:
        """Stop the source, run what it had delivered through the pipeline, the log and the outlets,
        then close the recording (``reason`` in its summary) and the outlets. Idempotent."""
        if self._started:
            self.source.stop()
            self._started = False
            self._drain()
            if self.pose_feed is not None:
                self.pose_feed.stop()
                self._take_poses()
        if self.recorder is not None:
            self.stop_recording(reason)
        self.stop_publishing()

    def _drain(self) -> None:
        """Read what the stopped source still holds (and its last state changes) through the same path."""
        self._log_source()
        read = -1
        while self.frames_read != read:
            read = self.frames_read
            self._read(0.0)
        self._log_source()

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

    @property
    def no_frames_alarm(self) -> str | None:
        """One line when the source has delivered nothing for ``no_frames_alarm_s`` since it started
        (a stream that does not exist, a port with no device on it), naming what it waits for."""
        if not self._started or self.first_frame_at_s is not None:
            return None
        waited = time.monotonic() - self._started_at_s
        if waited < self.no_frames_alarm_s:
            return None
        why = f": {self.state_reason}" if self.state_reason else ""
        return f"no frames in {waited:.0f} s ({self._state.value}{why})"

    # the tick
    def poll(self, timeout: float = 0.0) -> bool:
        """Drain the source once; True when there is something new to draw (a map or a state).

        ``timeout``: how long to wait for frames (0 for the window's tick; a
        headless loop waits so that it wakes when frames arrive).
        """
        if self._started:
            self._log_source()  # first: the reason of a state change is known when it is told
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

    def _log_source(self) -> None:
        """The source's state changes and STATUS packets since the last call: into the log."""
        changes, statuses = self.source.state_changes(), self.source.status_messages()
        if changes:
            self.state_reason = changes[-1].reason
        if self.recorder is not None and (changes or statuses):
            self.recorder.source_log(changes, statuses)  # a recorded outage replays as one

    def _read(self, timeout: float) -> bool:
        """Read what the source queued: into the log, through the pipeline, to the outlets; True on
        a new map."""
        block = self.source.read(timeout)
        if self.pose_feed is not None:  # the poses that arrived meanwhile, before the frames
            self._take_poses()
        if block is None or not len(block):
            return False
        if self.until_s is not None and block.host_time_s[-1] >= self.until_s:
            keep = int(np.searchsorted(block.host_time_s, self.until_s, side="left"))
            self.frames_after_end += len(block) - keep
            if keep == 0:
                return False
            block = block.slice(0, keep)
        if self.pose_feed is not None and self.pose_feed.jaw_gap_from_pose:  # in place of the encoder's
            block = dataclasses.replace(block, jaw_gap_mm=self.pose_feed.jaw_gap_mm(block.host_time_s))
        if self.first_frame_at_s is None:
            self.first_frame_at_s = float(block.host_time_s[0])  # its arrival
        self.frames_read += len(block)
        self._rate_frames += len(block)
        if self.recorder is not None:
            self._record(block)
        if not self._ensure_pipeline(block.info):
            if self.publisher is not None:  # the frames still go out; there are no maps
                self._publish(block, [])
            return False
        if self._take(self.pipeline.process(block), block):
            # a new map to draw: its newest frame arrived at this host time
            self._last_arrival_s = float(block.host_time_s[-1])
            return True
        return False

    def set_pose_feed(self, feed) -> None:
        """Take the tool's poses from ``feed`` (``app.pose_feed.PoseFeed``; None: none) from now; with
        ``jaw_gap_from_pose`` its jaw angle is the frames' jaw gap (a ``setting`` event says so)."""
        old, self.pose_feed = self.pose_feed, feed
        if old is not None:
            old.stop()
        if feed is not None and self._started:
            feed.start()
        what = "" if feed is None else feed.label
        jaw = f"the jaw angle of {feed.label}" if feed is not None and feed.jaw_gap_from_pose else "the encoder"
        for key, value, text in (("pose_source", what, f"tool pose from {what or 'nowhere'}"),
                                 ("jaw_gap_from", jaw, f"jaw gap from {jaw}")):
            if self.settings.get(key, "" if key == "pose_source" else "the encoder") != value:
                self.note_setting(key, value, text)

    def _take_poses(self) -> None:
        """The pose source's new poses into the log, its silences and returns said."""
        feed = self.pose_feed
        poses = feed.poll()
        if poses and self.recorder is not None:
            self.recorder.poses(poses, feed.label)
        for state, text in feed.changes():
            if self.recorder is not None:
                self.recorder.event("pose_source", text, state=state, source=feed.label)
            if self.on_pose_status is not None:
                self.on_pose_status(text)

    def note_rendered(self) -> None:
        """The window shows the newest map (drawn, or the same picture already on screen): count it
        and measure arrival-to-pixels latency."""
        self._renders += 1
        if self._last_arrival_s is not None:
            lat = (time.monotonic() - self._last_arrival_s) * 1e3
            self.rates.latency_ms = lat
            self.rates.latencies_ms.append(lat)
            self._last_arrival_s = None

    def _ensure_pipeline(self, info: DeviceInfo) -> bool:
        """A pipeline for ``info``; False (``pipeline_error`` says why) if it refuses that device."""
        if self.pipeline is None or info != self._pipeline_info:
            self._pipeline_info = info
            try:
                self.pipeline = self._make_pipeline(info)
            except ValueError as exc:  # e.g. a device the device file does not describe
                self.pipeline = None
                self.pipeline_error = " ".join(str(exc).split())
                return False
            self.pipeline_error = None
            for text in self.sensor.opened(info, measured_at(self.source)):
                self._sensor_event(CALIBRATION_EVENT, text)
            self.history.clear()
            if self.selected is not None and not (
                    self.selected[0] < info.rows and self.selected[1] < info.cols):
                self.selected = None
            self._take_state(self._state)
        return self.pipeline is not None

    def _t_s_now(self) -> float:
        """The maps' clock now (s from the stream's first frame), extrapolated from the newest live map."""
        if self._clock is None:
            return 0.0
        t_s, t_host = self._clock
        return t_s + (time.monotonic() - t_host)

    def _take_state(self, state: SourceState) -> None:
        """Tell the pipeline the source's state at the maps' time now (t_s); keep its "no data" map."""
        m = self.pipeline.set_source_state(state, self._t_s_now(), self.state_reason)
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
            if len(self.pending_cues) > MAX_PENDING_CUES:  # a headless run plays none: they grew for hours
                del self.pending_cues[:-MAX_PENDING_CUES]
            for edge in m.edges:  # every raised and cleared edge, as the pipeline made it
                self.alert_log.append(edge)
                if edge.active:
                    self.alerts_raised += 1
                else:
                    self.alerts_cleared += 1
                if self.recorder is not None:
                    self.recorder.alert(edge)
        if self.pipeline is not None:
            for kind, text, data in self.sensor.maps(self.pipeline, maps):
                self._sensor_event(kind, text, **data)
        self.latest = maps[-1]
        if self.latest.live:
            self._clock = (self.latest.t_s, time.monotonic())
        return True

    @property
    def warnings(self) -> list[str]:
        """Every one-line warning about the sensor so far (its calibration, gains that moved), oldest first."""
        return self.sensor.warnings

    def _sensor_event(self, kind: str, text: str, **data) -> None:
        self._sensor_events.append((kind, text, data))
        if self.recorder is not None:
            self.recorder.event(kind, text, **data)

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
        """Record from now. A recording after another of this session says where that one ended and
        what was not recorded between (a ``recording`` event), and every setting starts the log."""
        if self.recorder is not None:
            raise ValueError("already recording: stop the current recording first")
        self.recorder = recorder
        if self._recording_ended is not None:
            ended = dict(self._recording_ended)
            at_s, frames_read = ended.pop("_at_s"), ended.pop("_frames_read")
            recorder.continues({**ended, "gap_s": round(time.monotonic() - at_s, 3),
                                "frames_not_recorded": self.frames_read - frames_read})
        for key, value in self.settings.items():
            recorder.setting(key, value, f"{key} is {value} at the start of the recording")
        for kind, text, data in self._sensor_events:  # what was said of the sensor before it began
            recorder.event(kind, text, **data)
        self.sensor.start_recording()

    def stop_recording(self, reason: str = "stopped"):
        """Close the recording (what it holds is safe, then indexed); returns it (None if none)."""
        rec, self.recorder = self.recorder, None
        if rec is not None:
            data = self.sensor.record(self.pipeline)  # the sensor over the recording: its log's last event
            rec.event(HEALTH_EVENT, health_text(data), **data)
            self.last_recording = rec.stop(reason)
            self._recording_ended = {"previous_log": str(rec.path), "previous_stop_reason": reason,
                                     "previous_frames": int(getattr(self.last_recording, "frames", 0)),
                                     "_at_s": time.monotonic(), "_frames_read": self.frames_read}
        return rec

    def add_marker(self, text: str, **data) -> None:
        """A marker in the log and on the events stream (``t_s``: at that time from the first frame)."""
        if self.recorder is None and self.publisher is None:
            raise ValueError("not recording: start a recording before adding a marker")
        if self.recorder is not None:
            self.recorder.marker(text or "marker", **data)
        if self.publisher is not None:
            self.publisher.marker(text or "marker", **data)

    def note_setting(self, key: str, value, text: str) -> None:
        """A setting changed from now (e.g. the overforce threshold, which changes what the alerts
        mean; the sound the surgeon hears): an event in the log and on the events stream."""
        self.settings[key] = value
        if self.recorder is not None:
            self.recorder.setting(key, value, text)
        if self.publisher is not None:
            self.publisher.event({"kind": "setting", "key": key, "value": value, "text": text})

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
        rate = info.sample_rate_hz / (self.pipeline.hop_frames if self.pipeline is not None else 1)
        try:
            self.publisher.publish(block, maps, rate)
        except (OSError, RuntimeError, ValueError) as exc:
            self.error = f"publishing on LSL stopped: {exc}"
            self.stop_publishing()

    def _record(self, block: FrameBlock) -> None:
        try:
            self.recorder.write(block)
        except OSError as exc:  # a full disk: what was flushed is kept, closed and indexed as it is
            self.error = f"recording stopped: {exc}"
            self.stop_recording("error")
