"""Palpate recordings: crash-safe MCAP logs of raw frames and events.

A log is an MCAP file (PlotJuggler and Foxglove Studio open it) with

- ``/palpate/frames``: raw frames, ``ros1`` encoding with a ``ros1msg`` schema
  (``palpate/FrameChunk``): a few consecutive frames per message;
- ``/palpate/events``: JSON events (markers, alerts, source state changes);
- metadata ``palpate.recording``, ``palpate.device`` (the ``DeviceInfo``) and,
  at a clean close, ``palpate.summary``; attachments for the device file and the
  calibration file, so a log is self-contained.

The writer closes a chunk and flushes (and fsyncs) the file at least every
``flush_interval_s`` (0.1 s), so a crash loses at most that much. The reader
parses MCAP itself (not through the ``mcap`` reader) so that it can open a log
truncated by a crash: it then scans records up to the last intact one and says
how much it recovered. The layout is documented in ``docs/recording.md``.
"""

from __future__ import annotations

import json
import math
import mmap
import os
import struct
import time
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
from devices.types import DeviceInfo, FrameBlock, SourceStats

try:  # the mcap writer compresses with zstandard when it is installed
    import zstandard
except ImportError:  # pragma: no cover - zstandard ships with the mcap extra
    zstandard = None

FORMAT_NAME = "palpate-recording"
FORMAT_VERSION = 1
FRAMES_TOPIC = "/palpate/frames"
EVENTS_TOPIC = "/palpate/events"
FRAME_SCHEMA_NAME = "palpate/FrameChunk"
EVENT_SCHEMA_NAME = "palpate/Event"
FRAMES_CHANNEL_ID = 1  # ids the writer assigns; the reader falls back on them
EVENTS_CHANNEL_ID = 2
DEVICE_ATTACHMENT = "device_file"
CALIBRATION_ATTACHMENT = "calibration_file"

FRAME_SCHEMA = """\
# Palpate raw frames, format 1: n consecutive frames of one tactile array.
# counts: ADC counts, C order (frame, row, col, channel); channel 0 is the
# rigid-element film, channel 1 the total-force film; rows run along the jaw.
# seq: packet sequence numbers (wrap at 2**32); device_time_us: device clock;
# host_time_s: host arrival time (time.monotonic() of the recording host).
uint16 rows
uint16 cols
uint16 channels
uint32[] seq
uint64[] device_time_us
float64[] host_time_s
int16[] counts
"""

EVENT_SCHEMA = json.dumps({
    "title": EVENT_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "marker, alert, state, status or recorder"},
        "text": {"type": "string"},
        "time_s": {"type": "number", "description": "seconds since the first frame"},
    },
    "required": ["kind", "text"],
})

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT = 0x06, 0x07, 0x08, 0x09
_OP_ATTACHMENT_INDEX, _OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX = 0x0A, 0x0B, 0x0C, 0x0D
_OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0E, 0x0F
_FOOTER_RECORD_BYTES = 1 + 8 + 20
_MAX_CHUNK_BYTES = 256 * 1024 * 1024  # refuse to inflate anything larger (a damaged size field)
_MAX_FRAMES_PER_MESSAGE = 100
JAW_EVENT_INTERVAL_NS = 100_000_000  # a jaw event at least every 0.1 s while a gap is reported
_GAP_LIST_LIMIT = 1000

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_FRAME_HEAD = struct.Struct("<HHHI")
_MSG_HEAD = struct.Struct("<HIQQ")


# ---------------------------------------------------------------- frame codec

def encode_frames(block: FrameBlock) -> bytes:
    """One ``palpate/FrameChunk`` message (ros1 serialisation, little-endian)."""
    n = len(block)
    rows, cols, channels = block.info.shape
    return b"".join((
        _FRAME_HEAD.pack(rows, cols, channels, n),
        np.ascontiguousarray(block.seq, dtype="<u4").tobytes(),
        _U32.pack(n),
        np.ascontiguousarray(block.device_time_us, dtype="<u8").tobytes(),
        _U32.pack(n),
        np.ascontiguousarray(block.host_time_s, dtype="<f8").tobytes(),
        _U32.pack(n * rows * cols * channels),
        np.ascontiguousarray(block.counts, dtype="<i2").tobytes(),
    ))


def decode_frames(data: bytes | memoryview, info: DeviceInfo) -> FrameBlock:
    """Inverse of ``encode_frames``; FileFormatError when the bytes do not fit ``info``."""
    try:
        rows, cols, channels, n = _FRAME_HEAD.unpack_from(data, 0)
        if (rows, cols, channels) != info.shape:
            raise FileFormatError(
                f"frame message is {rows}x{cols}x{channels}, the device is "
                f"{info.rows}x{info.cols}x{info.channels}")
        off = _FRAME_HEAD.size
        seq = np.frombuffer(data, "<u4", n, off)
        off += 4 * n
        n_dev = _U32.unpack_from(data, off)[0]
        dev = np.frombuffer(data, "<u8", n, off + 4)
        off += 4 + 8 * n
        n_host = _U32.unpack_from(data, off)[0]
        host = np.frombuffer(data, "<f8", n, off + 4)
        off += 4 + 8 * n
        n_counts = _U32.unpack_from(data, off)[0]
        size = n * rows * cols * channels
        counts = np.frombuffer(data, "<i2", size, off + 4)
        off += 4 + 2 * size
    except (struct.error, ValueError) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"frame message is malformed ({exc})") from None
    if n_dev != n or n_host != n or n_counts != size or off != len(data):
        raise FileFormatError("frame message array lengths do not agree")
    return FrameBlock(info, counts.reshape(n, rows, cols, channels).astype(np.int16),
                      seq.astype(np.uint32), dev.astype(np.uint64), host.astype(np.float64))


def device_metadata(info: DeviceInfo) -> dict[str, str]:
    """``DeviceInfo`` as MCAP metadata (strings that round-trip exactly)."""
    return {
        "rows": str(info.rows),
        "cols": str(info.cols),
        "channels": str(info.channels),
        "sample_rate_hz": repr(float(info.sample_rate_hz)),
        "volts_per_count": json.dumps([float(v) for v in info.volts_per_count]),
        "pitch_mm": repr(float(info.pitch_mm)),
        "device_id": info.device_id,
    }


def device_from_metadata(meta: Mapping[str, str]) -> DeviceInfo:
    try:
        vpc = json.loads(meta["volts_per_count"])
        if not (isinstance(vpc, list) and all(isinstance(v, int | float) for v in vpc)):
            raise ValueError("volts_per_count is not a list of numbers")
        return DeviceInfo(
            rows=int(meta["rows"]), cols=int(meta["cols"]),
            sample_rate_hz=float(meta["sample_rate_hz"]),
            volts_per_count=tuple(float(v) for v in vpc),
            pitch_mm=float(meta["pitch_mm"]), device_id=str(meta.get("device_id", "")),
            channels=int(meta.get("channels", "2")),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise FileFormatError(f"device metadata is malformed ({exc})") from None


# ---------------------------------------------------------------- gaps

@dataclass(frozen=True)
class Gap:
    """Frames missing between two recorded frames (by device time): lost packets or a pause."""

    start_s: float
    duration_s: float
    missing_frames: int

    def as_dict(self) -> dict[str, float | int]:
        return {"start_s": self.start_s, "duration_s": self.duration_s,
                "missing_frames": self.missing_frames}


def find_gaps(seq: np.ndarray, time_s: np.ndarray, rate_hz: float,
              previous: tuple[int, float] | None = None) -> list[Gap]:
    """Gaps in a run of frames (vectorised): consecutive frames more than 1.5 periods apart.

    Time, not the sequence number, decides: protocol v1 numbers every packet
    (HELLO and STATUS too), so a sequence step above one need not be a lost
    frame. ``previous`` is the (seq, time_s) of the frame before the run, if any.
    """
    t = np.asarray(time_s, dtype=np.float64)
    if previous is not None:
        t = np.concatenate([[previous[1]], t])
    if len(t) < 2:
        return []
    period = 1.0 / rate_hz
    dt = np.diff(t)
    idx = np.flatnonzero(dt > 1.5 * period)
    missing = np.rint(dt[idx] / period).astype(np.int64) - 1
    return [Gap(round(float(t[i]) + period, 9), round(float(dt[i]) - period, 9), int(m))
            for i, m in zip(idx, missing, strict=True)]


# ---------------------------------------------------------------- writer

def _utc_iso(unix_ns: int) -> str:
    return datetime.fromtimestamp(unix_ns / 1e9, UTC).isoformat(timespec="milliseconds")


class LogWriter:
    """Writes one recording. Not thread-safe: one thread (the recorder's worker) owns it.

    ``attachments`` maps a name (``device_file``, ``calibration_file``, ...) to
    ``(media_type, bytes)``. Call ``write_block`` for frames, ``write_event``
    for events, ``maybe_flush`` now and then when no frames arrive, and
    ``close(stats)`` at the end. Every OSError (a full disk) propagates;
    what was flushed before it stays readable.
    """

    def __init__(self, path: str | os.PathLike[str], info: DeviceInfo, *, source: str = "",
                 attachments: Mapping[str, tuple[str, bytes]] | None = None,
                 flush_interval_s: float = 0.1, fsync: bool = True,
                 compression: str = "zstd", chunk_size: int = 256 * 1024,
                 stream: IO[bytes] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        if not (0.0 < flush_interval_s <= 0.25):
            raise InvalidValueError(
                f"flush_interval_s must be in (0, 0.25] s to keep a crash's loss under 250 ms, "
                f"got {flush_interval_s!r}")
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
        self._file = stream if stream is not None else open(self.path, "wb")  # noqa: SIM115
        self._closed = False
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._writer.start(profile="", library=f"palpate {_palpate_version()}")
        self.start_unix_ns = time.time_ns()
        self._writer.add_metadata("palpate.recording", {
            "format": FORMAT_NAME,
            "format_version": str(FORMAT_VERSION),
            "started_utc": _utc_iso(self.start_unix_ns),
            "start_unix_ns": str(self.start_unix_ns),
            "source": source,
            "software": f"palpate {_palpate_version()}",
            "frames_topic": FRAMES_TOPIC,
            "events_topic": EVENTS_TOPIC,
        })
        self._writer.add_metadata("palpate.device", device_metadata(info))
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
        self.gaps: list[Gap] = []
        self.gap_count = 0
        self.missing_frames = 0
        self._first_ns: int | None = None  # timeline of the first frame (unix ns)
        self._last: tuple[int, int, int, float] | None = None  # seq, dev_us, timeline ns, host s
        self._offset_ns = 0  # timeline = first_ns + (device_us - dev0) * 1000 + offset_ns
        self._dev0 = 0
        self._pending_events: list[tuple[str, str, dict[str, Any]]] = []
        self._last_jaw: tuple[int, int] | None = None  # (gap um, log ns) of the last jaw event
        self._last_block_monotonic = time.monotonic()
        self._last_flush = time.monotonic()
        self._sync()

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
            if self._last is not None and t_ns[0] <= self._last[2]:
                # device clock went back: continue from the previous frame by host time
                host_dt_ns = int(max(float(block.host_time_s[a]) - self._last[3], 0.0) * 1e9)
                shift = self._last[2] + max(host_dt_ns, 1) - int(t_ns[0])
                self._offset_ns += shift
                t_ns = t_ns + shift
            segments.append((a, b, t_ns))
            self._last = (int(block.seq[b - 1]), int(dev[b - 1]), int(t_ns[-1]),
                          float(block.host_time_s[b - 1]))
        return segments

    def write_block(self, block: FrameBlock) -> None:
        """Append frames (split into messages of at most 100 frames)."""
        if block.info != self.info:
            raise InvalidValueError(
                f"{self.path}: block from device {block.info.device_id!r} "
                f"({block.info.rows}x{block.info.cols}) does not match the recording's")
        if len(block) == 0:
            return
        prev = None
        if self._last is not None:
            prev = (self._last[0], (self._last[2] - self._first_ns) / 1e9)
        for a, b, t_ns in self._timeline_ns(block):
            if self._pending_events:  # events from before the first frame go first, at its time
                pending, self._pending_events = self._pending_events, []
                for kind, text, data in pending:
                    self._add_event(kind, text, data, self._first_ns)
            seg_t_s = (t_ns - self._first_ns) / 1e9
            new_gaps = find_gaps(block.seq[a:b], seg_t_s, self.info.sample_rate_hz, prev)
            prev = (int(block.seq[b - 1]), float(seg_t_s[-1]))
            self.gap_count += len(new_gaps)
            self.missing_frames += sum(g.missing_frames for g in new_gaps)
            self.gaps.extend(new_gaps[: max(_GAP_LIST_LIMIT - len(self.gaps), 0)])
            for m in range(a, b, _MAX_FRAMES_PER_MESSAGE):
                e = min(m + _MAX_FRAMES_PER_MESSAGE, b)
                log_ns = int(t_ns[m - a])
                self._writer.add_message(self._frames_channel, log_ns,
                                         encode_frames(block.slice(m, e)), log_ns,
                                         sequence=(self.frames + m - a) & 0xFFFFFFFF)
                if block.jaw_gap_mm is not None:
                    self._maybe_jaw_event(block, m, e, t_ns[m - a:e - a])
            self.frames += b - a
        self._last_block_monotonic = time.monotonic()
        self.maybe_flush()

    def _maybe_jaw_event(self, block: FrameBlock, a: int, b: int, t_ns: np.ndarray) -> None:
        """``jaw`` events where the gap changed by 1 um or more, and 0.1 s after the last one."""
        gaps = block.jaw_gap_mm[a:b]
        ok = np.isfinite(gaps)
        if not ok.any():
            return
        um = np.where(ok, np.round(np.where(ok, gaps, 0.0) * 1000.0), -1).astype(np.int64)
        prev = -2 if self._last_jaw is None else self._last_jaw[0]
        changed = np.flatnonzero(ok & (um != np.concatenate([[prev], um[:-1]])))
        last_ns = -JAW_EVENT_INTERVAL_NS if self._last_jaw is None else self._last_jaw[1]
        first_ok = int(np.flatnonzero(ok)[0])
        if not changed.size and int(t_ns[first_ok]) - last_ns >= JAW_EVENT_INTERVAL_NS:
            changed = np.array([first_ok])
        for i in changed:
            i = int(i)
            self._add_event("jaw", f"jaw gap {int(um[i])} um", {
                "gap_um": int(um[i]), "device_time_us": int(block.device_time_us[a + i])}, int(t_ns[i]))
            self._last_jaw = (int(um[i]), int(t_ns[i]))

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
        self._add_event(kind, text, data, self._last[2] + int(since_s * 1e9))

    def _add_event(self, kind: str, text: str, data: dict[str, Any], log_ns: int) -> None:
        first = self._first_ns if self._first_ns is not None else log_ns
        payload = {"kind": str(kind), "text": str(text), "time_s": (log_ns - first) / 1e9, **data}
        self._writer.add_message(self._events_channel, log_ns, _json_bytes(payload), log_ns)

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
        return (self._last[2] - self._first_ns) / 1e9 + 1.0 / self.info.sample_rate_hz

    def close(self, stats: SourceStats | None = None, reason: str = "") -> None:
        """Write the summary, the MCAP index and footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            for kind, text, data in self._pending_events:  # events of a log with no frames
                self._add_event(kind, text, data, self.start_unix_ns)
            self._pending_events = []
            s = stats or SourceStats()
            self._writer.flush()
            self._writer.add_metadata("palpate.summary", {
                "frames": str(self.frames),
                "duration_s": repr(self.duration_s),
                "first_frame_unix_ns": str(self._first_ns or self.start_unix_ns),
                "gap_count": str(self.gap_count),
                "missing_frames": str(self.missing_frames),
                "gaps": json.dumps([g.as_dict() for g in self.gaps]),
                "corrupt": str(s.corrupt), "dropped": str(s.dropped),
                "reconnects": str(s.reconnects),
                "ended_utc": _utc_iso(time.time_ns()),
                "stop_reason": reason,
            })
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


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    if value is None or isinstance(value, str | int | bool):
        return value
    return str(value)


def _json_bytes(payload: dict[str, Any]) -> bytes:
    """Strict JSON (NaN and infinities become null) so any JSON reader takes it."""
    return json.dumps(_json_safe(payload), allow_nan=False).encode()


def _palpate_version() -> str:
    try:
        from importlib.metadata import version

        return version("palpate")
    except Exception:  # noqa: BLE001 - not installed: a source checkout
        return "0+unknown"


# ---------------------------------------------------------------- reader

@dataclass(frozen=True)
class LogEvent:
    """An event from the events channel; ``time_s`` is seconds since the first frame."""

    time_s: float
    kind: str
    text: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Attachment:
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class ChunkFrames:
    """The frames of one MCAP chunk, decoded, with each frame's time since the first frame."""

    block: FrameBlock | None
    time_s: np.ndarray
    first_frame: int
    events: tuple[LogEvent, ...]


def _string(buf, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n > len(buf):
        raise FileFormatError("string runs past its record")
    return bytes(buf[off:off + n]).decode("utf-8"), off + n


def _string_map(buf, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    end = off + n
    if end > len(buf):
        raise FileFormatError("map runs past its record")
    out = {}
    while off < end:
        k, off = _string(buf, off)
        v, off = _string(buf, off)
        out[k] = v
    return out, end


_READ_ERRORS = (struct.error, ValueError, UnicodeDecodeError, IndexError, KeyError,
                OverflowError, TypeError, MemoryError)


class Recording:
    """An open log (``open_recording``): its device, index, events and frames.

    ``complete`` is False when the log had no valid footer (a crash): it was
    then read in recovery mode up to the last intact record; ``recovered_frames``
    says how many frames that gave back (0 for a complete log) and
    ``lost_bytes`` how many bytes at the end could not be read.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._fh = open(self.path, "rb")  # noqa: SIM115
        except FileNotFoundError:
            raise FileFormatError(f"{self.path}: no such recording") from None
        except IsADirectoryError:
            raise FileFormatError(f"{self.path}: is a directory, not a recording") from None
        try:
            size = os.fstat(self._fh.fileno()).st_size
            if size == 0:
                raise FileFormatError(f"{self.path}: empty file (zero bytes), not a recording")
            self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
            self.size = size
            if self._mm[:8] != MAGIC:
                raise FileFormatError(f"{self.path}: not an MCAP recording (bad magic bytes)")
            self._init_state()
            if not self._open_complete():
                self._init_state()
                self._scan_recover()
        except BaseException:
            self.close()
            raise
        self._cache: dict[int, ChunkFrames] = {}

    def _init_state(self) -> None:
        self.complete = False
        self.info: DeviceInfo | None = None
        self.recording_meta: dict[str, str] = {}
        self.summary_meta: dict[str, str] = {}
        self.attachments: dict[str, Attachment] = {}
        self._channels: dict[int, str] = {FRAMES_CHANNEL_ID: FRAMES_TOPIC,
                                          EVENTS_CHANNEL_ID: EVENTS_TOPIC}
        self._chunks: list[tuple[int, int, int, int, bool]] = []  # start_ns, end_ns, off, len, events
        self.frames = 0
        self.recovered_frames = 0
        self._scan_corrupt = 0  # chunks the recovery scan dropped
        self._damaged: set[int] = set()  # indexed chunks that failed to decode
        self.lost_bytes = 0
        self.gaps: list[Gap] = []
        self.gap_count = 0
        self.missing_frames = 0
        self.stats = SourceStats()
        self.first_ns = 0
        self.duration_s = 0.0
        self._events: list[LogEvent] | None = None
        self._jaw: tuple[np.ndarray, np.ndarray] | None = None
        self._chunk_start_s: np.ndarray | None = None

    # -- complete logs: footer, summary section, indexed metadata
    def _open_complete(self) -> bool:
        mm, size = self._mm, self.size
        foot = size - 8 - _FOOTER_RECORD_BYTES
        if size < 8 + _FOOTER_RECORD_BYTES + 8 or mm[size - 8:] != MAGIC:
            return False
        try:
            op, length = _REC.unpack_from(mm, foot)
            if op != _OP_FOOTER or length != 20:
                return False
            summary_start, _offsets, summary_crc = struct.unpack_from("<QQI", mm, foot + 9)
            if not (8 < summary_start < foot):
                return False
            if summary_crc and zlib.crc32(mm[summary_start:foot + 9 + 16]) != summary_crc:
                return False
            meta_offsets: dict[str, int] = {}
            off = summary_start
            while off < foot:
                op, length = _REC.unpack_from(mm, off)
                body = off + 9
                if body + length > foot:
                    return False
                if op == _OP_CHUNK_INDEX:
                    start, end, c_off, c_len = struct.unpack_from("<QQQQ", mm, body)
                    idx, _ = _channel_offsets_map(mm, body + 32)
                    if c_off + c_len > size:
                        return False
                    self._chunks.append((start, end, c_off, c_len,
                                         EVENTS_CHANNEL_ID in idx or not idx))
                elif op == _OP_METADATA_INDEX:
                    m_off, _m_len = struct.unpack_from("<QQ", mm, body)
                    name, _ = _string(mm, body + 16)
                    meta_offsets[name] = m_off
                elif op == _OP_ATTACHMENT_INDEX:
                    a_off = _U64.unpack_from(mm, body)[0]
                    att = self._attachment_at(a_off)
                    self.attachments[att.name] = att
                elif op == _OP_CHANNEL:
                    cid = _U16.unpack_from(mm, body)[0]
                    topic, _ = _string(mm, body + 4)
                    self._channels[cid] = topic
                off = body + length
            for name in ("palpate.recording", "palpate.device", "palpate.summary"):
                if name not in meta_offsets:
                    return False
            self.recording_meta = self._metadata_at(meta_offsets["palpate.recording"])[1]
            self.info = device_from_metadata(self._metadata_at(meta_offsets["palpate.device"])[1])
            self._apply_summary(self._metadata_at(meta_offsets["palpate.summary"])[1])
        except (FileFormatError, *_READ_ERRORS):
            return False
        self._chunks.sort()
        self.complete = True
        return True

    def _metadata_at(self, off: int) -> tuple[str, dict[str, str]]:
        op, length = _REC.unpack_from(self._mm, off)
        if op != _OP_METADATA or off + 9 + length > self.size:
            raise FileFormatError("metadata index points at something else")
        body = memoryview(self._mm)[off + 9:off + 9 + length]
        try:
            name, o = _string(body, 0)
            meta, _ = _string_map(body, o)
        finally:
            body.release()
        return name, meta

    def _attachment_at(self, off: int) -> Attachment:
        op, length = _REC.unpack_from(self._mm, off)
        if op != _OP_ATTACHMENT or off + 9 + length > self.size:
            raise FileFormatError("attachment index points at something else")
        return _parse_attachment(bytes(self._mm[off + 9:off + 9 + length]))

    def _apply_summary(self, meta: Mapping[str, str]) -> None:
        self.summary_meta = dict(meta)
        self.frames = int(meta["frames"])
        self.duration_s = float(meta["duration_s"])
        self.first_ns = int(meta["first_frame_unix_ns"])
        self.gap_count = int(meta["gap_count"])
        self.missing_frames = int(meta["missing_frames"])
        gaps = json.loads(meta["gaps"])
        self.gaps = [Gap(float(g["start_s"]), float(g["duration_s"]), int(g["missing_frames"]))
                     for g in gaps]
        self.stats = SourceStats(frames=self.frames, corrupt=int(meta["corrupt"]),
                                 dropped=int(meta["dropped"]), reconnects=int(meta["reconnects"]))

    # -- recovery: scan records from the start up to the last intact one
    def _scan_recover(self) -> None:
        mm, size = self._mm, self.size
        off = 8
        events: list[LogEvent] = []
        last_intact = 8
        prev: tuple[int, float] | None = None
        pending_chunks: list[int] = []
        while off + 9 <= size:
            op, length = _REC.unpack_from(mm, off)
            body = off + 9
            if body + length > size or op == 0 or 0x10 <= op < 0x80:
                break  # a torn record at the end, or lost sync in damaged bytes
            try:
                if op == _OP_METADATA:
                    name, meta = self._metadata_at(off)
                    if name == "palpate.recording":
                        self.recording_meta = meta
                    elif name == "palpate.device":
                        self.info = device_from_metadata(meta)
                    elif name == "palpate.summary":
                        self.summary_meta = meta
                elif op == _OP_ATTACHMENT:
                    att = _parse_attachment(bytes(mm[body:body + length]))
                    self.attachments[att.name] = att
                elif op == _OP_CHUNK:
                    start, end = struct.unpack_from("<QQ", mm, body)
                    pending_chunks.append(len(self._chunks))
                    self._chunks.append((start, end, off, 9 + length, True))
                elif op == _OP_CHANNEL:
                    cid = _U16.unpack_from(mm, body)[0]
                    self._channels[cid] = _string(mm, body + 4)[0]
                elif op in (_OP_FOOTER, _OP_DATA_END):
                    last_intact = size  # the data section is whole; only the index is damaged
                    break
            except (FileFormatError, *_READ_ERRORS):
                if op == _OP_CHUNK:
                    self._scan_corrupt += 1
            off = body + length
            last_intact = off
        if self.info is None:
            raise FileFormatError(
                f"{self.path}: truncated or damaged beyond recovery "
                f"(no device description in its first {last_intact} bytes)")
        self.lost_bytes = size - last_intact
        # decode every surviving chunk: verifies CRCs, counts frames, finds gaps and events
        good = []
        rate = self.info.sample_rate_hz
        t_first: int | None = None
        last_t_ns = 0
        for i in pending_chunks:
            try:
                block, t_ns, evs, _first = self._decode_chunk(i)
            except (FileFormatError, *_READ_ERRORS):
                self._scan_corrupt += 1
                continue
            good.append(self._chunks[i])
            events.extend(evs)
            if block is None or len(block) == 0:
                continue
            if t_first is None:
                t_first = int(t_ns[0])
            t_s = (t_ns - t_first) / 1e9
            new = find_gaps(block.seq, t_s, rate, prev)
            self.gap_count += len(new)
            self.missing_frames += sum(g.missing_frames for g in new)
            self.gaps.extend(new[: max(_GAP_LIST_LIMIT - len(self.gaps), 0)])
            prev = (int(block.seq[-1]), float(t_s[-1]))
            self.frames += len(block)
            last_t_ns = int(t_ns[-1])
        self._chunks = sorted(good)
        self.first_ns = t_first or _int_or(self.recording_meta.get("start_unix_ns"), 0)
        if t_first is not None:
            self.duration_s = (last_t_ns - t_first) / 1e9 + 1.0 / rate
        self.recovered_frames = self.frames
        self.stats = SourceStats(frames=self.frames)
        try:  # closed cleanly but the index is damaged: the source's counters survive
            m = self.summary_meta
            self.stats = SourceStats(self.frames, int(m["corrupt"]), int(m["dropped"]),
                                     int(m["reconnects"]))
        except (KeyError, ValueError):
            pass
        self._events = sorted(
            (LogEvent((e.data.pop("_log_ns") - self.first_ns) / 1e9, e.kind, e.text, e.data)
             for e in events), key=lambda e: e.time_s)

    # -- chunks
    def _decode_chunk(self, i: int) -> tuple[FrameBlock | None, np.ndarray, list[LogEvent], int]:
        """Frames (with their timeline in unix ns) and raw events of chunk ``i``."""
        assert self.info is not None
        _s, _e, off, length, _ev = self._chunks[i]
        mm = self._mm
        op, rec_len = _REC.unpack_from(mm, off)
        if op != _OP_CHUNK or off + 9 + rec_len > self.size:
            raise FileFormatError(f"{self.path}: chunk index points at byte {off}, not a chunk")
        body = off + 9
        _start, _end, usize, crc = struct.unpack_from("<QQQI", mm, body)
        compression, o = _string(mm, body + 28)
        (clen,) = _U64.unpack_from(mm, o)
        o += 8
        if o + clen > body + rec_len or usize > _MAX_CHUNK_BYTES:
            raise FileFormatError(f"{self.path}: chunk at byte {off} is damaged (sizes)")
        raw = mm[o:o + clen]
        if compression == "zstd":
            if zstandard is None:
                raise FileFormatError(f"{self.path}: zstd chunks need the zstandard package")
            try:
                data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
            except zstandard.ZstdError as exc:
                raise FileFormatError(f"{self.path}: chunk at byte {off} is damaged ({exc})") from None
        elif compression == "":
            data = raw
        elif compression == "lz4":
            try:
                import lz4.frame
            except ImportError:
                raise FileFormatError(f"{self.path}: lz4 chunks need the lz4 package") from None
            data = lz4.frame.decompress(raw)
        else:
            raise FileFormatError(f"{self.path}: unknown chunk compression {compression!r}")
        if len(data) != usize or (crc and zlib.crc32(data) != crc):
            raise FileFormatError(f"{self.path}: chunk at byte {off} is damaged (CRC mismatch)")
        blocks: list[FrameBlock] = []
        starts: list[int] = []
        events: list[LogEvent] = []
        first_frame = -1
        p = 0
        view = memoryview(data)
        while p + 9 <= len(data):
            rop, rlen = _REC.unpack_from(data, p)
            rb = p + 9
            if rb + rlen > len(data):
                raise FileFormatError(f"{self.path}: chunk at byte {off} is damaged (records)")
            if rop == _OP_CHANNEL:
                cid = _U16.unpack_from(data, rb)[0]
                self._channels[cid] = _string(data, rb + 4)[0]
            elif rop == _OP_MESSAGE:
                cid, sequence, log_ns, _pub = _MSG_HEAD.unpack_from(data, rb)
                topic = self._channels.get(cid)
                payload = view[rb + _MSG_HEAD.size:rb + rlen]
                if topic == FRAMES_TOPIC:
                    blk = decode_frames(payload, self.info)
                    if first_frame < 0:
                        first_frame = sequence
                    blocks.append(blk)
                    starts.append(log_ns)
                elif topic == EVENTS_TOPIC:
                    ev = json.loads(bytes(payload))
                    if isinstance(ev, dict):
                        ev.pop("time_s", None)
                        events.append(LogEvent(0.0, str(ev.pop("kind", "")),
                                               str(ev.pop("text", "")), {**ev, "_log_ns": log_ns}))
            p = rb + rlen
        if not blocks:
            return None, np.empty(0, np.int64), events, 0
        block = FrameBlock.concatenate(blocks) if len(blocks) > 1 else blocks[0]
        t_parts = []
        for blk, log_ns in zip(blocks, starts, strict=True):
            dev = blk.device_time_us.astype(np.int64)
            t_parts.append(log_ns + (dev - dev[0]) * 1000)
        return block, np.concatenate(t_parts), events, first_frame

    @property
    def chunk_count(self) -> int:
        return len(self._chunks)

    @property
    def chunk_start_s(self) -> np.ndarray:
        """Time of each chunk's first message, s since the first frame (read-only, cached)."""
        if self._chunk_start_s is None or len(self._chunk_start_s) != len(self._chunks):
            starts = np.fromiter((c[0] for c in self._chunks), np.int64, len(self._chunks))
            self._chunk_start_s = (starts - self.first_ns) / 1e9
            self._chunk_start_s.flags.writeable = False
        return self._chunk_start_s

    def chunk(self, i: int) -> ChunkFrames:
        """Chunk ``i`` decoded (cached); a damaged chunk reads as empty and is counted."""
        hit = self._cache.get(i)
        if hit is not None:
            return hit
        try:
            block, t_ns, raw_events, first = self._decode_chunk(i)
        except (FileFormatError, *_READ_ERRORS):
            self._damaged.add(i)
            block, t_ns, raw_events, first = None, np.empty(0, np.int64), [], 0
        events = tuple(
            LogEvent((e.data.pop("_log_ns") - self.first_ns) / 1e9, e.kind, e.text, e.data)
            for e in raw_events)
        out = ChunkFrames(block, (t_ns - self.first_ns) / 1e9, first, events)
        if len(self._cache) >= 4:
            self._cache.pop(next(iter(self._cache)))
        self._cache[i] = out
        return out

    def chunk_at(self, time_s: float) -> int:
        """Index of the chunk holding the first frame at or after ``time_s``.

        A chunk's start is its first message's, which may be an event written
        with the frames of the chunk before (a jaw gap, an alert): so step back
        while the chunk before still holds a frame at or after ``time_s``.
        """
        starts = self.chunk_start_s
        i = max(int(np.searchsorted(starts, time_s, side="right")) - 1, 0)
        j = i - 1
        while j >= 0:
            before = self.chunk(j).time_s
            if len(before):  # (a chunk of events only holds no frame either way)
                if before[-1] < time_s:
                    break
                i = j
            j -= 1
        return i

    @property
    def events(self) -> list[LogEvent]:
        """Every event, in time order (decodes only the chunks that hold events)."""
        if self._events is None:
            out: list[LogEvent] = []
            for i, c in enumerate(self._chunks):
                if c[4]:
                    out.extend(self.chunk(i).events)
            self._events = sorted(out, key=lambda e: e.time_s)
        return self._events

    @property
    def jaw_track(self) -> tuple[np.ndarray, np.ndarray]:
        """The recorded jaw gap: (time_s, gap_mm) of every ``jaw`` event (empty if none)."""
        if self._jaw is None:
            jaw = [(e.time_s, e.data.get("gap_um")) for e in self.events if e.kind == "jaw"]
            jaw = [(t, float(g) / 1000.0) for t, g in jaw if isinstance(g, int | float) and g > 0]
            t = np.array([j[0] for j in jaw], dtype=float)
            g = np.array([j[1] for j in jaw], dtype=float)
            self._jaw = (t, g)
        return self._jaw

    def jaw_gap_at(self, time_s: np.ndarray) -> np.ndarray | None:
        """The jaw gap (mm) at each time: the last jaw event's at or before it (NaN before the first);
        None if the log has no jaw gap."""
        t, g = self.jaw_track
        if not t.size:
            return None
        i = np.searchsorted(t, np.asarray(time_s, dtype=float), side="right") - 1
        return np.where(i >= 0, g[np.maximum(i, 0)], np.nan)

    def with_jaw_gap(self, block: FrameBlock, time_s: np.ndarray) -> FrameBlock:
        """``block`` carrying the recorded jaw gap at its frames' times (unchanged if none)."""
        gaps = self.jaw_gap_at(time_s)
        if gaps is None:
            return block
        return FrameBlock(block.info, block.counts, block.seq, block.device_time_us, block.host_time_s, gaps)

    def blocks(self, start_s: float = 0.0, stop_s: float | None = None) -> Iterator[tuple[FrameBlock, np.ndarray]]:
        """Frames in ``[start_s, stop_s)`` chunk by chunk, with each frame's time since the first
        (and the recorded jaw gap, if any)."""
        i = self.chunk_at(start_s) if start_s > 0 else 0
        for j in range(i, len(self._chunks)):
            c = self.chunk(j)
            if c.block is None:
                continue
            a = int(np.searchsorted(c.time_s, start_s, side="left")) if start_s > 0 else 0
            b = len(c.time_s) if stop_s is None else int(np.searchsorted(c.time_s, stop_s, "left"))
            if a < b:
                yield (self.with_jaw_gap(c.block.slice(a, b), c.time_s[a:b]), c.time_s[a:b])
            if stop_s is not None and b < len(c.time_s):
                return

    def read(self, start_s: float = 0.0, stop_s: float | None = None) -> FrameBlock | None:
        """All frames in ``[start_s, stop_s)`` as one block (None when there are none)."""
        parts = [b for b, _t in self.blocks(start_s, stop_s)]
        if not parts:
            return None
        return FrameBlock.concatenate(parts) if len(parts) > 1 else parts[0]

    def verify(self) -> dict[str, int | bool]:
        """Decode every chunk (CRCs checked): frames readable against frames claimed."""
        self._cache.clear()
        frames = 0
        for i in range(len(self._chunks)):
            c = self.chunk(i)
            frames += 0 if c.block is None else len(c.block)
            self._cache.clear()
        damaged = self.corrupt_chunks
        return {"frames_read": frames, "damaged_chunks": damaged,
                "ok": damaged == 0 and frames == self.frames}

    @property
    def corrupt_chunks(self) -> int:
        """Damaged chunks: dropped by the recovery scan, or found so far when reading."""
        return self._scan_corrupt + len(self._damaged)

    def close(self) -> None:
        mm = getattr(self, "_mm", None)
        if mm is not None:
            mm.close()
            self._mm = None
        fh = getattr(self, "_fh", None)
        if fh is not None:
            fh.close()
            self._fh = None

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        """The facts ``palpate info --json`` prints."""
        assert self.info is not None
        cal = self.attachments.get(CALIBRATION_ATTACHMENT)
        dev = self.attachments.get(DEVICE_ATTACHMENT)
        return {
            "path": str(self.path),
            "format_version": int(self.recording_meta.get("format_version", "0") or 0),
            "started_utc": self.recording_meta.get("started_utc", ""),
            "source": self.recording_meta.get("source", ""),
            "duration_s": self.duration_s,
            "frames": self.frames,
            "complete": self.complete,
            "recovered_frames": self.recovered_frames,
            "lost_bytes": self.lost_bytes,
            "corrupt_chunks": self.corrupt_chunks,
            "rows": self.info.rows,
            "cols": self.info.cols,
            "pitch_mm": self.info.pitch_mm,
            "device": {
                "device_id": self.info.device_id,
                "rows": self.info.rows, "cols": self.info.cols,
                "channels": self.info.channels,
                "sample_rate_hz": self.info.sample_rate_hz,
                "volts_per_count": list(self.info.volts_per_count),
                "pitch_mm": self.info.pitch_mm,
                "device_file": dev is not None,
            },
            "calibration": None if cal is None else {
                "name": CALIBRATION_ATTACHMENT, "media_type": cal.media_type,
                "bytes": len(cal.data),
            },
            "gaps": [g.as_dict() for g in self.gaps],
            "gap_count": self.gap_count,
            "missing_frames": self.missing_frames,
            "corrupt": self.stats.corrupt,
            "dropped": self.stats.dropped,
            "reconnects": self.stats.reconnects,
            "events": len(self.events),
            "markers": sum(e.kind == "marker" for e in self.events),
        }


def _channel_offsets_map(buf, off: int) -> tuple[dict[int, int], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    out = {}
    for k in range(n // 10):
        cid, pos = struct.unpack_from("<HQ", buf, off + 10 * k)
        out[cid] = pos
    return out, off + n


def _int_or(text: str | None, default: int) -> int:
    try:
        return int(text) if text is not None else default
    except ValueError:
        return default


def _parse_attachment(body: bytes) -> Attachment:
    _log, _create = struct.unpack_from("<QQ", body, 0)
    name, o = _string(body, 16)
    media, o = _string(body, o)
    (n,) = _U64.unpack_from(body, o)
    o += 8
    if o + n + 4 > len(body):
        raise FileFormatError("attachment data runs past its record")
    data = body[o:o + n]
    (crc,) = _U32.unpack_from(body, o + n)
    if crc and zlib.crc32(body[:o + n]) != crc:
        raise FileFormatError(f"attachment {name!r} is damaged (CRC mismatch)")
    return Attachment(name, media, data)


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a log for reading; recovery mode when it was cut short. FileFormatError otherwise."""
    return Recording(path)


__all__ = [
    "CALIBRATION_ATTACHMENT", "DEVICE_ATTACHMENT", "EVENTS_TOPIC", "FRAMES_TOPIC",
    "FRAME_SCHEMA", "Attachment", "ChunkFrames", "Gap", "LogEvent", "LogWriter", "Recording",
    "decode_frames", "encode_frames", "find_gaps", "open_recording",
]
