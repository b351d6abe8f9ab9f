"""The recorder: writes frames and events to a log on its own thread, so the reader never waits on a disk.

``recorder.start(info=...)`` (or ``start()``: the log opens at the first block),
then ``submit(block)``, ``log_event`` and ``mark`` from the thread that reads the
source; each call only queues, the worker writes. What a session's source, pipeline
and settings become in a log (state changes, STATUS packets, alert edges, markers,
setting changes) is decided in one place, ``app.recording``; this only writes.

A write error (a full disk, a vanished drive) stops the recorder cleanly: the
file keeps everything flushed before it (it then opens in recovery mode),
``error`` holds one line naming the file, and ``on_error`` is called (from the
worker thread) so the app can raise an alert.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from devices.errors import InvalidValueError
from devices.log.writer import LogWriter, check_flush_interval
from devices.outpath import LOG_SUFFIX as RECORDING_SUFFIX  # one suffix for every log
from devices.types import DeviceInfo, FrameBlock, SourceStats


def default_recordings_dir() -> Path:
    """Where recordings go by default: ``<user data dir>/palpate/recordings``."""
    import platformdirs

    return Path(platformdirs.user_data_dir("palpate", appauthor=False)) / "recordings"


def default_recording_path(label: str = "palpate", directory: str | os.PathLike[str] | None = None,
                           now: datetime | None = None) -> Path:
    """A new, readable file name, e.g. ``2026-12-13_14-05-02_palpate-sim.mcap``."""
    folder = Path(directory) if directory is not None else default_recordings_dir()
    stamp = (now or datetime.now()).strftime("%Y-%m-%d_%H-%M-%S")
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", label).strip("-.") or "palpate"
    path = folder / f"{stamp}_{safe}{RECORDING_SUFFIX}"
    k = 2
    while path.exists():
        path = folder / f"{stamp}_{safe}-{k}{RECORDING_SUFFIX}"
        k += 1
    return path


@dataclass(frozen=True)
class RecordingResult:
    """What a finished recording holds. ``error`` is None when it closed cleanly."""

    path: Path
    frames: int
    duration_s: float
    created: bool
    error: str | None
    dropped_blocks: int


_STOP = object()
MAX_EARLY_EVENTS = 1000  # events before the first DeviceInfo (the log cannot open without one)


class Recorder:
    """Records one log. ``start`` once, feed it, ``stop`` once (``stop`` is idempotent).

    ``path`` None picks ``default_recording_path(label)`` in the user's data
    directory. ``attachments`` map a name to ``(media_type, bytes)``
    (``devices.log.DEVICE_ATTACHMENT``, ``CALIBRATION_ATTACHMENT``); ``metadata`` are
    extra metadata records (``devices.log.FILES_METADATA``).
    """

    def __init__(self, path: str | os.PathLike[str] | None = None, *, label: str = "palpate",
                 source_name: str = "", attachments: Mapping[str, tuple[str, bytes]] | None = None,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 flush_interval_s: float = 0.1, fsync: bool = True, max_queue_blocks: int = 10000,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.path = Path(path) if path is not None else default_recording_path(label)
        self._source_name = source_name or label
        self._attachments = dict(attachments or {})
        self._metadata = {k: dict(v) for k, v in (metadata or {}).items()}
        check_flush_interval(flush_interval_s)
        self._flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=max_queue_blocks)
        self._on_error = on_error
        self._thread: threading.Thread | None = None
        self._writer: LogWriter | None = None
        self._info: DeviceInfo | None = None
        self._lock = threading.Lock()
        self._error: str | None = None
        self._frames = 0
        self._duration_s = 0.0
        self._dropped_blocks = 0
        self._pushed_stats: SourceStats | None = None
        self._stopping = threading.Event()
        self._result: RecordingResult | None = None
        self._stream_factory: Callable[[Path], Any] | None = None  # tests inject failing files
        self._early_events: list[tuple[str, str, dict[str, Any]]] = []
        self._early_poses: list[tuple[Any, str]] = []
        self._stop_reason = "stopped"

    # ---- control (any thread)
    def start(self, info: DeviceInfo | None = None) -> None:
        """Start the worker; the log opens now with ``info``, else at the first block."""
        if self._thread is not None:
            raise InvalidValueError(f"recorder for {self.path} was already started")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._info = info
        self._thread = threading.Thread(target=self._run, name=f"recorder {self.path.name}",
                                        daemon=True)
        self._thread.start()

    def submit(self, block: FrameBlock) -> bool:
        """Hand a block to the worker without waiting; False if not recording or the queue is full."""
        if not self.running:
            return False
        try:
            self._queue.put_nowait(("block", block))
            return True
        except queue.Full:
            with self._lock:
                self._dropped_blocks += 1
            return False

    def log_event(self, kind: str, text: str = "", **data: Any) -> None:
        """Queue an event for the events channel (never blocks)."""
        if self.running:
            try:
                self._queue.put_nowait(("event", kind, text, data))
            except queue.Full:
                with self._lock:
                    self._dropped_blocks += 1

    def submit_poses(self, poses: list, source: str) -> None:
        """Queue tool poses (``devices.poses.PoseSample``) of the pose source ``source`` (never blocks)."""
        if self.running and poses:
            try:
                self._queue.put_nowait(("poses", list(poses), source))
            except queue.Full:
                with self._lock:
                    self._dropped_blocks += 1

    def mark(self, text: str) -> None:
        """A marker with the user's text at the current end of the recording."""
        self.log_event("marker", text)

    def stop(self, timeout: float = 10.0, reason: str = "stopped",
             stats: SourceStats | None = None) -> RecordingResult:
        """Finish the log (summary, index, footer) and join the worker.

        ``stats``: the link statistics of the source over the recording (corrupt, dropped,
        reconnects, skipped) for the summary.
        """
        if self._result is not None:
            return self._result
        if self._thread is not None:
            self._stop_reason = reason
            self._pushed_stats = stats
            self._stopping.set()
            # Never block here: a worker that failed with a full queue drains nothing,
            # and a put() would hang the caller (the GUI) forever. The worker also
            # stops on an empty queue once _stopping is set.
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait((_STOP, reason))
            # a worker still writing what was queued (a slow disk, a loaded machine) is waited
            # for while it makes progress: giving up would leave the log without its end
            idle_s, queued = 0.0, self._queue.qsize()
            while self._thread.is_alive() and idle_s < timeout:
                self._thread.join(0.25)
                now_queued = self._queue.qsize()
                idle_s = 0.0 if now_queued < queued else idle_s + 0.25
                queued = now_queued
        with self._lock:
            self._result = RecordingResult(self.path, self._frames, self._duration_s,
                                           self.path.exists() and self._writer is not None,
                                           self._error, self._dropped_blocks)
        return self._result

    # ---- status (any thread)
    @property
    def running(self) -> bool:
        return (self._thread is not None and self._thread.is_alive()
                and self._error is None and not self._stopping.is_set())

    @property
    def error(self) -> str | None:
        return self._error

    @property
    def frames(self) -> int:
        return self._frames

    @property
    def duration_s(self) -> float:
        return self._duration_s

    # ---- worker
    def _run(self) -> None:
        try:
            if self._info is not None:
                self._open(self._info)
            while not self._drain(0.05):
                if self._writer is not None:
                    self._writer.maybe_flush()
        except Exception as exc:  # noqa: BLE001 - any failure stops the log cleanly, named
            self._fail(exc)
            return
        try:
            if self._writer is not None:
                self._writer.close(stats=self._pushed_stats or SourceStats(self._frames),
                                   reason=self._stop_reason)
        except Exception as exc:  # noqa: BLE001
            self._fail(exc)

    def _drain(self, timeout: float) -> bool:
        """Handle queued items; True when told to stop."""
        try:
            item = self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return self._stopping.is_set()
        while True:
            if item[0] is _STOP:
                self._stop_reason = item[1]
                return True
            if item[0] == "block":
                self._write(item[1])
            elif item[0] == "poses":
                self._poses(item[1], item[2])
            else:
                self._event(item[1], item[2], **item[3])
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return self._stopping.is_set()

    def _open(self, info: DeviceInfo) -> None:
        stream = self._stream_factory(self.path) if self._stream_factory else None
        self._writer = LogWriter(self.path, info, source=self._source_name,
                                 attachments=self._attachments, metadata=self._metadata,
                                 flush_interval_s=self._flush_interval_s, fsync=self._fsync,
                                 stream=stream)
        for kind, text, data in self._early_events:  # what came before the log could open, first
            self._writer.write_event(kind, text, **data)
        self._early_events.clear()
        for pose, source in self._early_poses:
            self._writer.write_poses([pose], source)
        self._early_poses = []

    def _write(self, block: FrameBlock) -> None:
        if self._writer is None:
            self._open(block.info)
        assert self._writer is not None
        self._writer.write_block(block)
        with self._lock:
            self._frames = self._writer.frames
            self._duration_s = self._writer.duration_s

    def _poses(self, poses: list, source: str) -> None:
        if self._writer is None and self._info is not None:
            self._open(self._info)
        if self._writer is None:  # the log opens at the first frame: the writer places them from it
            self._early_poses = (self._early_poses + [(p, source) for p in poses])[-MAX_EARLY_EVENTS:]
            return
        self._writer.write_poses(poses, source)

    def _event(self, kind: str, text: str, **data: Any) -> None:
        if self._writer is None:
            info = self._info
            if info is None:  # kept for the log's start; bounded, as a port may flap for hours
                if len(self._early_events) < MAX_EARLY_EVENTS:
                    self._early_events.append((kind, text, data))
                return
            self._open(info)
        assert self._writer is not None
        self._writer.write_event(kind, text, **data)

    def _fail(self, exc: BaseException) -> None:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        if self._writer is not None and not isinstance(exc, OSError):
            try:  # not a write error (e.g. another device after a reconnect): close it properly
                self._writer.close(stats=self._pushed_stats, reason=f"error: {detail}")
                self._writer.flushed_frames = self._writer.frames
            except Exception:  # noqa: BLE001 - then it stays a recoverable file
                pass
        kept = self._writer.flushed_frames if self._writer is not None else 0
        message = (f"recording to {self.path} stopped: {detail}; "
                   f"the {kept} frames flushed before it are kept")
        with self._lock:
            self._frames = kept
            self._duration_s = kept / self._writer.info.sample_rate_hz if self._writer else 0.0
            self._error = " ".join(message.split())
        if self._writer is not None:
            self._writer.abort()
        if self._on_error is not None:
            try:
                self._on_error(self._error)
            except Exception:  # noqa: BLE001, S110 - a broken callback must not hide the error
                pass

