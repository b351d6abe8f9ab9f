"""``ReplaySource``: a recording played back as a device (a ``FrameSource``).

Frames come out with their recorded timing (the device clock, gaps included)
scaled by ``speed`` (0.1x-10x), on the source's own worker thread. Pause,
step one frame or one window, seek to a time and loop over a range work while
it plays. Sequence numbers and device times are delivered exactly as recorded;
``host_time_s`` is the moment each frame was due on this host. A seek or a loop
wrap makes time jump: ``discontinuities`` counts them so a consumer can reset
its history (the pipeline's window).
"""

from __future__ import annotations

import os
import time

import numpy as np

from devices.errors import InvalidValueError
from devices.log import LogEvent, Recording, open_recording
from devices.threaded_source import ThreadedSource
from devices.types import DeviceInfo, FrameBlock, SourceState
from feedback.pipeline_settings import PipelineSettings

MIN_SPEED = 0.1
MAX_SPEED = 10.0
_MIN_SLEEP_S = 0.004  # deliver in batches at most ~250 times a second
_MAX_SLEEP_S = 0.02


class ReplaySource(ThreadedSource):
    """Play a log. ``path_or_recording``: a path, or an open ``Recording`` (then not closed here).

    ``window_s`` is what ``step_window`` advances (default: the pipeline's window);
    ``max_queue_s`` bounds what waits unread: when the reader falls behind, the
    replay clock holds instead of dropping frames.
    """

    def __init__(self, path_or_recording: str | os.PathLike[str] | Recording, *,
                 speed: float = 1.0, loop: tuple[float, float] | bool | None = None,
                 paused: bool = False, window_s: float | None = None,
                 max_queue_s: float = 5.0) -> None:
        if isinstance(path_or_recording, Recording):
            self._rec, self._owns = path_or_recording, False
        else:
            self._rec, self._owns = open_recording(path_or_recording), True
        assert self._rec.info is not None
        self._info: DeviceInfo = self._rec.info
        rate = self._info.sample_rate_hz
        if window_s is None:
            window_s = PipelineSettings().window_s
        if not (np.isfinite(window_s) and window_s > 0):
            raise InvalidValueError(f"window_s must be positive, got {window_s!r}")
        self._window_frames = max(int(round(window_s * rate)), 1)
        self._max_queue_frames = max(int(max_queue_s * rate), 1)
        # the clock holds at _max_queue_frames; only steps past it can meet the hard bound
        super().__init__(max_queued_frames=2 * self._max_queue_frames + self._window_frames,
                         info=self._info)
        self._cv = self._changed
        self._speed = self._check_speed(speed)
        self._paused = bool(paused)
        self._loop: tuple[float, float] | None = None
        self._state = SourceState.CONNECTING
        self.discontinuities = 0
        # cursor: the next frame to deliver is frame j of chunk i
        self._i = 0
        self._j = 0
        self._ended = False
        # media clock: media time = anchor_media + (now - anchor_wall) * speed while playing
        self._media_s = 0.0
        self._anchor_media = 0.0
        self._anchor_wall = time.monotonic()
        # the recorded source states (connecting/streaming/stalled/disconnected), in time order
        live = {st.value: st for st in (SourceState.CONNECTING, SourceState.STREAMING,
                                        SourceState.STALLED, SourceState.DISCONNECTED)}
        recorded = [(e.time_s, live[e.data.get("state")], e.text) for e in self._rec.events
                    if e.kind == "state" and e.data.get("state") in live]
        self._state_times = np.array([t for t, _s, _r in recorded], dtype=np.float64)
        self._state_values = [(st, reason) for _t, st, reason in recorded]
        self._state_next = 0
        self._seek_locked(0.0)
        self.discontinuities = 0
        if loop is True:
            self.set_loop(0.0, self.duration_s)
        elif loop:
            self.set_loop(*loop)

    # ---- FrameSource (the rest is ThreadedSource's)
    thread_name = "replay"
    stopped_reason = "replay stopped"

    def start(self) -> None:
        with self._cv:
            if self._thread is not None or self._stopping.is_set():
                return
            self._anchor_wall = time.monotonic()
            self._anchor_media = self._media_s
            self._set_state_locked(self._recorded_state_at(self._media_s), "replay started")
        super().start()

    def stop(self) -> None:
        super().stop()
        if self._owns:
            self._rec.close()

    # ---- transport controls (any thread)
    @property
    def recording(self) -> Recording:
        return self._rec

    @property
    def duration_s(self) -> float:
        return self._rec.duration_s

    @property
    def events(self) -> list[LogEvent]:
        with self._cv:
            return self._rec.events

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = self._check_speed(value)
        with self._cv:
            self._reanchor()
            self._speed = value
            self._cv.notify_all()

    def set_speed(self, value: float) -> None:
        self.speed = value

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def at_end(self) -> bool:
        return self._ended

    @property
    def position_s(self) -> float:
        """Replay time now: where the media clock is (s since the first frame)."""
        with self._cv:
            return self._media_now(time.monotonic())

    @property
    def frame_index(self) -> int:
        """Index (from 0, in the recording) of the next frame to deliver."""
        with self._cv:
            if self._ended:
                return self._rec.frames
            c = self._rec.chunk(self._i)
            return c.first_frame + self._j

    @property
    def window_frames(self) -> int:
        return self._window_frames

    def pause(self) -> None:
        with self._cv:
            if not self._paused:
                self._media_s = self._media_now(time.monotonic())
                self._paused = True
                self._cv.notify_all()

    def resume(self) -> None:
        """Play on from here; at the end of the log (no loop), play again from the start."""
        with self._cv:
            if self._stopping.is_set():
                return
            if self._ended and self._loop is None:
                self._seek_locked(0.0)
            if self._paused or self._state is SourceState.STOPPED:
                self._paused = False
                self._anchor_media = self._media_s
                self._anchor_wall = time.monotonic()
                if self._state is SourceState.STOPPED and self._thread is not None:
                    self._set_state_locked(self._recorded_state_at(self._media_s), "replay resumed")
                self._cv.notify_all()

    def step(self, frames: int = 1) -> int:
        """Pause and deliver the next ``frames`` frames now; returns how many there were."""
        if not (isinstance(frames, int | np.integer) and frames >= 1):
            raise InvalidValueError(f"frames must be a positive integer, got {frames!r}")
        with self._cv:
            if not self._paused:
                self._media_s = self._media_now(time.monotonic())
                self._paused = True
            n = self._emit_count(int(frames), time.monotonic())
            self._apply_recorded_states(self._media_s)
            self._cv.notify_all()
            return n

    def step_window(self) -> int:
        """Pause and deliver the next window (``window_s`` of frames)."""
        return self.step(self._window_frames)

    def seek(self, time_s: float) -> None:
        """Go to the first frame at or after ``time_s``; unread frames are discarded."""
        if not np.isfinite(time_s):
            raise InvalidValueError(f"seek time must be a finite number of seconds, got {time_s!r}")
        with self._cv:
            self._seek_locked(min(max(float(time_s), 0.0), self.duration_s))
            if not self._stopping.is_set() and self._thread:
                self._set_state_locked(self._recorded_state_at(self._media_s), "replay seek")
            self._cv.notify_all()

    def set_loop(self, start_s: float, stop_s: float) -> None:
        """Play ``[start_s, stop_s)`` over and over (from the next pass of ``stop_s``)."""
        if not (np.isfinite(start_s) and np.isfinite(stop_s) and 0 <= start_s < stop_s):
            raise InvalidValueError(
                f"loop range must satisfy 0 <= start < stop, got ({start_s!r}, {stop_s!r})")
        with self._cv:
            self._loop = (float(start_s), float(stop_s))
            self._cv.notify_all()

    def clear_loop(self) -> None:
        with self._cv:
            self._loop = None

    @property
    def loop(self) -> tuple[float, float] | None:
        return self._loop

    # ---- internals (hold self._cv)
    @staticmethod
    def _check_speed(value: float) -> float:
        value = float(value)
        if not (MIN_SPEED <= value <= MAX_SPEED):
            raise InvalidValueError(f"speed must be in {MIN_SPEED}..{MAX_SPEED}, got {value!r}")
        return value

    def _media_now(self, wall: float) -> float:
        if self._paused or self._thread is None or self._ended:
            return self._media_s
        return self._anchor_media + (wall - self._anchor_wall) * self._speed

    def _reanchor(self) -> None:
        wall = time.monotonic()
        self._media_s = self._media_now(wall)
        self._anchor_media, self._anchor_wall = self._media_s, wall

    def _recorded_state_at(self, t: float) -> SourceState:
        """The source's recorded state at replay time ``t`` (STREAMING when none was recorded)."""
        k = int(np.searchsorted(self._state_times, t, side="right"))
        self._state_next = k
        return self._state_values[k - 1][0] if k else SourceState.STREAMING

    def _apply_recorded_states(self, media_t: float) -> None:
        """Replay the state changes recorded up to ``media_t`` (a stall shows as a stall)."""
        while (self._state_next < len(self._state_times)
               and self._state_times[self._state_next] <= media_t):
            state, reason = self._state_values[self._state_next]
            self._set_state_locked(state, f"recorded: {reason}" if reason else "recorded")
            self._state_next += 1

    def _seek_locked(self, t: float, discard: bool = True) -> None:
        rec = self._rec
        self._ended = rec.chunk_count == 0
        self._i = rec.chunk_at(t)
        self._j = 0
        if not self._ended:
            ts = rec.chunk(self._i).time_s
            self._j = int(np.searchsorted(ts, t, side="left"))
            self._skip_exhausted()
        if discard:
            self._queue.clear()
            self._queued_frames = 0
        self._media_s = t
        self._anchor_media, self._anchor_wall = t, time.monotonic()
        self.discontinuities += 1
        if hasattr(self, "_state_times"):
            state = self._recorded_state_at(t)
            if self._thread is not None and not self._stopping.is_set() and not discard:
                self._set_state_locked(state, "replay loop")

    def _skip_exhausted(self) -> None:
        rec = self._rec
        while self._i < rec.chunk_count and self._j >= len(rec.chunk(self._i).time_s):
            self._i += 1
            self._j = 0
        if self._i >= rec.chunk_count:
            self._ended = True

    def _next_time(self) -> float | None:
        if self._ended:
            return None
        return float(self._rec.chunk(self._i).time_s[self._j])

    def _deliver(self, block: FrameBlock, host: np.ndarray, time_s: np.ndarray) -> None:
        # the recorded jaw gap replays with its frames (in them from format 3 on, else its events)
        gaps = block.jaw_gap_mm if self._rec.gaps_in_frames else self._rec.jaw_gap_at(time_s)
        self._push_locked(FrameBlock(self._info, block.counts, block.seq, block.device_time_us, host, gaps))

    def _emit_until(self, media_t: float, wall: float) -> None:
        """Deliver every frame due by replay time ``media_t`` (and before the loop end)."""
        stop = media_t
        if self._loop is not None and self._loop[1] <= media_t:
            stop = self._loop[1]
        while not self._ended and self._queued_frames < self._max_queue_frames:
            c = self._rec.chunk(self._i)
            side = "left" if stop < media_t else "right"
            k = int(np.searchsorted(c.time_s, stop, side=side))
            k = min(k, self._j + self._max_queue_frames - self._queued_frames)
            if k <= self._j:
                break
            assert c.block is not None
            t = c.time_s[self._j:k]
            host = self._anchor_wall + (t - self._anchor_media) / self._speed
            self._deliver(c.block.slice(self._j, k), host, t)
            self._j = k
            self._skip_exhausted()
        if self._loop is not None and media_t >= self._loop[1]:
            self._seek_locked(self._loop[0], discard=False)
            self._cv.notify_all()

    def _emit_count(self, n: int, wall: float) -> int:
        done = 0
        last_t = None
        while done < n and not self._ended:
            c = self._rec.chunk(self._i)
            k = min(self._j + n - done, len(c.time_s))
            assert c.block is not None
            t = c.time_s[self._j:k]
            self._deliver(c.block.slice(self._j, k), np.full(k - self._j, wall), t)
            done += k - self._j
            last_t = float(t[-1])
            self._j = k
            self._skip_exhausted()
        if last_t is not None:
            self._media_s = last_t
        return done

    def _run(self) -> None:
        with self._cv:
            while not self._stopping.is_set():
                wall = time.monotonic()
                if self._paused or self._ended:
                    if self._ended and not self._paused and self._loop is None:
                        if self._state is not SourceState.STOPPED:
                            self._media_s = self.duration_s
                            self._set_state_locked(SourceState.STOPPED, "end of recording")
                    if self._ended and self._loop is not None and not self._paused:
                        self._seek_locked(self._loop[0], discard=False)
                        if not self._ended:
                            continue
                        self._set_state_locked(SourceState.STOPPED, "loop range holds no frames")
                    self._cv.wait(0.1)
                    continue
                if self._queued_frames >= self._max_queue_frames:
                    self._reanchor()  # the reader is behind: hold the clock, drop nothing
                    self._cv.wait(0.05)
                    self._anchor_wall = time.monotonic()
                    continue
                media_t = self._media_now(wall)
                before = self._queued_frames
                self._emit_until(media_t, wall)
                self._apply_recorded_states(min(media_t, self._next_time() or media_t))
                if self._queued_frames != before:
                    self._cv.notify_all()
                nxt = self._next_time()
                if nxt is None:
                    continue
                sleep = (nxt - self._media_now(time.monotonic())) / self._speed
                self._cv.wait(min(max(sleep, _MIN_SLEEP_S), _MAX_SLEEP_S))
