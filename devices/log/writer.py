"""``LogWriter``: writes one crash-safe log (MCAP) of frames and events.

The writer closes a chunk and flushes (and fsyncs) the file at least every
``flush_interval_s`` (0.1 s), so a crash loses at most that much; metadata and
attachments go first, so a log is self-contained from its first kilobytes.
Each frame message's MCAP ``sequence`` is the index in the log of its first
frame, which lets a reader count the frames of a damaged chunk exactly.
"""

from __future__ import annotations

import collections
import os
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from devices.errors import InvalidValueError
from devices.log.format import (
    DEVICE_METADATA,
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    FORMAT_NAME,
    FORMAT_VERSION,
    FRAME_SCHEMA,
    FRAME_SCHEMA_NAME,
    FRAMES_TOPIC,
    MAX_FRAMES_PER_MESSAGE,
    RECORDING_METADATA,
    SUMMARY_METADATA,
    GapCounter,
    device_metadata,
    encode_frames,
    event_bytes,
    link_counters,
)
from devices.log.poses import POSE_SCHEMA, POSE_SCHEMA_NAME, POSES_TOPIC, pose_bytes
from devices.types import DeviceInfo, FrameBlock, SourceStats
from devices.version import software_version

try:  # the mcap writer compresses with zstandard when it is installed
    import zstandard
except ImportError:  # pragma: no cover - zstandard ships with the mcap extra
    zstandard = None

MAX_FLUSH_INTERVAL_S = 0.25
LAG_WINDOW_S = 5.0
MAX_PENDING_POSES = 1000  # poses kept from before the first frame (a tracker up before the sensor)


def utc_iso(unix_ns: int) -> str:
    return datetime.fromtimestamp(unix_ns / 1e9, UTC).isoformat(timespec="milliseconds")


def check_flush_interval(flush_interval_s: float) -> None:
    if not (0.0 < flush_interval_s <= MAX_FLUSH_INTERVAL_S):
        raise InvalidValueError(
            f"flush_interval_s must be in (0, {MAX_FLUSH_INTERVAL_S}] s to keep a crash's loss "
            f"under {MAX_FLUSH_INTERVAL_S * 1000:.0f} ms, got {flush_interval_s!r}")


class LogWriter:
    """Writes one recording. Not thread-safe: one thread (the recorder's worker) owns it.

    ``attachments`` maps a name (``device_file``, ``calibration_file``, ...) to
    ``(media_type, bytes)``; ``metadata`` maps a record's name (``palpate.files``) to its
    string fields, written after the recording's and the device's. Call ``write_block`` for frames, ``write_event``
    for events, ``maybe_flush`` now and then when no frames arrive, and
    ``close(stats)`` at the end. Every OSError (a full disk) propagates;
    what was flushed before it stays readable.
    """

    def __init__(self, path: str | os.PathLike[str], info: DeviceInfo, *, source: str = "",
                 attachments: Mapping[str, tuple[str, bytes]] | None = None,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 flush_interval_s: float = 0.1, fsync: bool = True,
                 compression: str = "zstd", chunk_size: int = 256 * 1024,
                 stream: IO[bytes] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        check_flush_interval(flush_interval_s)
        kinds = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE,
                 "lz4": CompressionType.LZ4}
        if compression not in kinds:
            raise InvalidValueError(f"compression must be one of {sorted(kinds)}, got {compression!r}")
        if compression == "zstd" and zstandard is None:
            compression = "none"
        self.path = Path(path)
        self.info = info
        self.flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._file = stream if stream is not None else open(self.path, "xb")  # noqa: SIM115
        self._closed = False
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression],
                              enable_data_crcs=True)
        version = software_version()
        self._writer.start(profile="", library=f"palpate {version}")
        self.start_unix_ns = time.time_ns()
        self._writer.add_metadata(RECORDING_METADATA, {
            "format": FORMAT_NAME,
            "format_version": str(FORMAT_VERSION),
            "started_utc": utc_iso(self.start_unix_ns),
            "start_unix_ns": str(self.start_unix_ns),
            "source": source,
            "software": f"palpate {version}",
            "software_version": version,
            "frames_topic": FRAMES_TOPIC,
            "events_topic": EVENTS_TOPIC,
        })
        self._writer.add_metadata(DEVICE_METADATA, device_metadata(info))
        for name, fields in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in fields.items()})
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(self.start_unix_ns, self.start_unix_ns, name,
                                        media_type, bytes(data))
        frame_schema = self._writer.register_schema(FRAME_SCHEMA_NAME, "ros1msg",
                                                    FRAME_SCHEMA.encode())
        event_schema = self._writer.register_schema(EVENT_SCHEMA_NAME, "jsonschema",
                                                    EVENT_SCHEMA.encode())
        self._frames_channel = self._writer.register_channel(FRAMES_TOPIC, "ros1", frame_schema)
        self._events_channel = self._writer.register_channel(EVENTS_TOPIC, "json", event_schema)
        self.frames = 0
        self.flushed_frames = 0  # frames known to be on disk (at the last successful flush)
        self._gaps = GapCounter(info.sample_rate_hz)
        self._first_ns: int | None = None  # timeline of the first frame (unix ns)
        self._last: tuple[int, float] | None = None  # timeline ns and host s of the newest frame
        self._offset_ns = 0  # timeline = first_ns + (device_us - dev0) * 1000 + offset_ns
        self._dev0 = 0
        self._pending_events: list[tuple[str, str, dict[str, Any]]] = []
        self._lags: collections.deque[tuple[float, int]] = collections.deque()  # (arrival s, timeline ns - arrival ns)
        self._poses_channel: int | None = None  # registered with the first pose
        self._pending_poses: list[tuple[Any, str]] = []  # poses before the first frame
        self.poses = 0
        self._last_block_monotonic = time.monotonic()
        self._last_flush = time.monotonic()
        self._sync()

    @property
    def gaps(self):
        return self._gaps.gaps

    @property
    def gap_count(self) -> int:
        return self._gaps.count

    @property
    def missing_frames(self) -> int:
        return self._gaps.missing_frames

    # timeline: the device clock, anchored to the wall clock at the first frame and
    # kept monotonic across a device clock reset (rebased on host arrival time)
    def _timeline_ns(self, block: FrameBlock) -> list[tuple[int, int, np.ndarray]]:
        dev = block.device_time_us.astype(np.int64)
        if self._first_ns is None:
            lag_s = max(time.monotonic() - float(block.host_time_s[0]), 0.0)
            self._first_ns = time.time_ns() - int(lag_s * 1e9)
            self._dev0 = int(dev[0])
        cuts = [0, *(np.flatnonzero(np.diff(dev) < 0) + 1).tolist(), len(dev)]
        segments = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if a == b:
                continue
            t_ns = self._first_ns + (dev[a:b] - self._dev0) * 1000 + self._offset_ns
            if self._last is not None and t_ns[0] <= self._last[0]:
                # device clock went back: continue from the previous frame by host time
                host_dt_ns = int(max(float(block.host_time_s[a]) - self._last[1], 0.0) * 1e9)
                shift = self._last[0] + max(host_dt_ns, 1) - int(t_ns[0])
                self._offset_ns += shift
                t_ns = t_ns + shift
            segments.append((a, b, t_ns))
            self._last = (int(t_ns[-1]), float(block.host_time_s[b - 1]))
            self._note_lag(self._last)
        return segments

    def _note_lag(self, last: tuple[int, float]) -> None:
        """Keep the timeline-minus-arrival of each block's newest frame over the last
        ``LAG_WINDOW_S``: a frame arrives late, never early, so the largest is the least delayed
        frame's, which places a pose by its arrival (``write_poses``) free of the blocks' jitter."""
        t_ns, host_s = last
        offset = t_ns - int(round(host_s * 1e9))
        lags = self._lags
        while lags and lags[-1][1] <= offset:  # a later block as early or earlier: the older never wins
            lags.pop()
        lags.append((host_s, offset))
        while lags[0][0] < host_s - LAG_WINDOW_S:
            lags.popleft()

    def write_block(self, block: FrameBlock) -> None:
        """Append frames (split into messages of at most 100 frames)."""
        if block.info != self.info:
            raise InvalidValueError(
                f"{self.path}: block from device {block.info.device_id!r} "
                f"({block.info.rows}x{block.info.cols}) does not match the recording's")
        if len(block) == 0:
            return
        for a, b, t_ns in self._timeline_ns(block):
            if self._pending_events:  # events from before the first frame go first, at its time
                pending, self._pending_events = self._pending_events, []
                for kind, text, data in pending:
                    self._add_event(kind, text, data, self._first_ns)
            self._gaps.feed((t_ns - self._first_ns) / 1e9)
            for m in range(a, b, MAX_FRAMES_PER_MESSAGE):
                e = min(m + MAX_FRAMES_PER_MESSAGE, b)
                log_ns = int(t_ns[m - a])
                self._writer.add_message(self._frames_channel, log_ns,
                                         encode_frames(block.slice(m, e)), log_ns,
                                         sequence=(self.frames + m - a) & 0xFFFFFFFF)
            self.frames += b - a
        if self._pending_poses:  # poses that arrived before the first frame, placed from it
            pending, self._pending_poses = self._pending_poses, []
            for pose, source in pending:
                self.write_poses([pose], source)
        self._last_block_monotonic = time.monotonic()
        self.maybe_flush()

    def write_event(self, kind: str, text: str = "", *, at_newest_frame: bool = False, **data: Any) -> None:
        """An event now: after the newest frame by the time since that frame was written.

        ``at_newest_frame`` puts it at the newest frame's time instead: what a
        writer that runs faster than real time (``palpate simulate``) wants, and
        what an event about the frames just written (an alert edge, which carries
        its own ``t_s``) means. Never earlier than the newest frame, so the log's
        chunks stay in the frames' order. Events before the first frame are
        written at the first frame's time.
        """
        if self._last is None:
            self._pending_events.append((kind, text, data))
            return
        since_s = 0.0 if at_newest_frame else max(time.monotonic() - self._last_block_monotonic, 0.0)
        self._add_event(kind, text, data, self._last[0] + int(since_s * 1e9))

    def _add_event(self, kind: str, text: str, data: dict[str, Any], log_ns: int) -> None:
        first = self._first_ns if self._first_ns is not None else log_ns
        self._writer.add_message(self._events_channel, log_ns,
                                 event_bytes(kind, text, (log_ns - first) / 1e9, data), log_ns)

    def write_poses(self, poses, source: str) -> None:
        """Tool poses (``devices.poses.PoseSample``) on the poses channel, each at its place on the
        timeline: its arrival (``host_time_s``, the frames' clock) plus the timeline-minus-arrival of
        the least delayed frame of the last 5 s, i.e. where a frame that arrived with it at once
        would be (before the first frame: kept, then placed the same way)."""
        if self._last is None:
            self._pending_poses.extend((p, source) for p in poses)
            del self._pending_poses[:-MAX_PENDING_POSES]
            return
        if self._poses_channel is None:
            schema = self._writer.register_schema(POSE_SCHEMA_NAME, "jsonschema", POSE_SCHEMA.encode())
            self._poses_channel = self._writer.register_channel(POSES_TOPIC, "json", schema,
                                                                {"source": source})
        offset_ns = self._lags[0][1]
        for pose in poses:
            log_ns = max(int(round(float(pose.host_time_s) * 1e9)) + offset_ns, 0)
            self._writer.add_message(self._poses_channel, log_ns,
                                     pose_bytes(pose, (log_ns - self._first_ns) / 1e9, source), log_ns)
            self.poses += 1

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and put it on disk (fsync)."""
        frames = self.frames
        self._writer.flush()
        self._sync()
        self.flushed_frames = frames

    def _sync(self) -> None:
        self._file.flush()
        if self._fsync:
            try:
                os.fsync(self._file.fileno())
            except (AttributeError, OSError, ValueError) as exc:
                if isinstance(exc, OSError) and exc.errno not in (None, 22):  # EINVAL: not a file
                    raise
        self._last_flush = time.monotonic()

    @property
    def duration_s(self) -> float:
        if self._last is None:
            return 0.0
        return (self._last[0] - self._first_ns) / 1e9 + 1.0 / self.info.sample_rate_hz

    def close(self, stats: SourceStats | None = None, reason: str = "") -> None:
        """Write the summary, the MCAP index and footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            for kind, text, data in self._pending_events:  # events of a log with no frames
                self._add_event(kind, text, data, self.start_unix_ns)
            self._pending_events = []
            self._writer.flush()
            self._writer.add_metadata(SUMMARY_METADATA, summary_metadata(
                frames=self.frames, duration_s=self.duration_s,
                first_frame_unix_ns=self._first_ns or self.start_unix_ns, gaps=self._gaps,
                stats=stats or SourceStats(), stop_reason=reason))
            self._writer.finish()
            self._sync()
        finally:
            self._file.close()

    def abort(self) -> None:
        """Close the file without the footer (after a write error): it reads in recovery mode."""
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def summary_metadata(*, frames: int, duration_s: float, first_frame_unix_ns: int, gaps: GapCounter,
                     stats: SourceStats, stop_reason: str) -> dict[str, str]:
    """The ``palpate.summary`` metadata record (docs/recording.md)."""
    import json

    return {
        "frames": str(frames),
        "duration_s": repr(float(duration_s)),
        "first_frame_unix_ns": str(first_frame_unix_ns),
        "gap_count": str(gaps.count),
        "missing_frames": str(gaps.missing_frames),
        "gaps": json.dumps([g.as_dict() for g in gaps.gaps]),
        **{name: str(value) for name, value in link_counters(stats).items()},
        "ended_utc": utc_iso(time.time_ns()),
        "stop_reason": stop_reason,
    }
