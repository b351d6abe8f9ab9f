"""The log format: topics, schemas, the frame message codec, device metadata, gaps.

What a log holds is described in ``docs/recording.md``; this module is its
single source in code. ``decode_frames`` is the zero-copy decoder of one
``palpate/FrameChunk`` message: four ``numpy.frombuffer`` views, no copy.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from devices import device_codec
from devices.errors import FileFormatError, InvalidValueError
from devices.types import DeviceInfo, FrameBlock, SourceStats

FORMAT_NAME = "palpate-recording"
# 2: frame messages end with lsl_time_s; 3: and then jaw_gap_um (format 1 and 2 logs still read)
FORMAT_VERSION = 3
FRAMES_TOPIC = "/palpate/frames"
EVENTS_TOPIC = "/palpate/events"
FRAME_SCHEMA_NAME = "palpate/FrameChunk"
EVENT_SCHEMA_NAME = "palpate/Event"
FRAMES_CHANNEL_ID = 1  # the ids Palpate's writer assigns; a reader that lost the channel records
EVENTS_CHANNEL_ID = 2  # (a torn first chunk) falls back on them
DEVICE_ATTACHMENT = "device_file"
CALIBRATION_ATTACHMENT = "calibration_file"
RECORDING_METADATA = "palpate.recording"
DEVICE_METADATA = "palpate.device"
SUMMARY_METADATA = "palpate.summary"
REPAIR_METADATA = "palpate.repair"
FILES_METADATA = "palpate.files"  # where the embedded device file and calibration came from
MAX_FRAMES_PER_MESSAGE = 100
GAP_LIST_LIMIT = 1000

FRAME_SCHEMA_V1 = """\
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
FRAME_SCHEMA_V2 = FRAME_SCHEMA_V1.replace("format 1", "format 2") + """\
# lsl_time_s: each frame's Lab Streaming Layer time stamp on the recording
# host's LSL clock (pylsl.local_clock()); empty (count 0) unless the source
# was an LSL stream. Format 1 messages end after counts.
float64[] lsl_time_s
"""
FRAME_SCHEMA = FRAME_SCHEMA_V2.replace("format 2", "format 3") + """\
# jaw_gap_um: the jaw gap at each frame in micrometres (-1: not known yet);
# empty (count 0) from a device that reports none. Format 2 messages end after
# lsl_time_s (their jaw gaps are jaw events).
int32[] jaw_gap_um
"""
NO_JAW_GAP_UM = -1

EVENT_SCHEMA = json.dumps({
    "title": EVENT_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "kind": {"type": "string",
                 "description": "marker, alert, state, status, recorder, simulation or repair"},
        "text": {"type": "string"},
        "time_s": {"type": "number", "description": "seconds since the first frame"},
    },
    "required": ["kind", "text"],
})

_U32 = struct.Struct("<I")
_FRAME_HEAD = struct.Struct("<HHHI")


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
    log_time: int = 0
    create_time: int = 0


# ---------------------------------------------------------------- frame messages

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
        _U32.pack(0 if block.lsl_time_s is None else n),
        b"" if block.lsl_time_s is None else np.ascontiguousarray(block.lsl_time_s, dtype="<f8").tobytes(),
        _U32.pack(0 if block.jaw_gap_mm is None else n),
        b"" if block.jaw_gap_mm is None else jaw_gap_um(block.jaw_gap_mm).tobytes(),
    ))


def jaw_gap_um(gap_mm: np.ndarray) -> np.ndarray:
    """Jaw gaps in mm (NaN unknown) as the frame message's ``<i4`` micrometres (-1 unknown)."""
    gap = np.asarray(gap_mm, dtype=np.float64)
    ok = np.isfinite(gap)
    return np.where(ok, np.round(np.where(ok, gap, 0.0) * 1000.0), NO_JAW_GAP_UM).astype("<i4")


def frames_in_message(data: bytes | memoryview) -> int:
    """How many frames a frame message says it holds (its header only)."""
    try:
        return int(_FRAME_HEAD.unpack_from(data, 0)[3])
    except struct.error:
        raise FileFormatError("frame message is shorter than its header") from None


def decode_frames(data: bytes | memoryview, info: DeviceInfo) -> FrameBlock:
    """Inverse of ``encode_frames`` without copying; FileFormatError when the bytes do not fit ``info``."""
    try:
        rows, cols, channels, n = _FRAME_HEAD.unpack_from(data, 0)
        if (rows, cols, channels) != info.shape:
            raise FileFormatError(
                f"frame message is {rows}x{cols}x{channels}, the device is "
                f"{info.rows}x{info.cols}x{info.films}")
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
        lsl = jaw = None
        if off < len(data):  # format 2: the LSL time stamps, none (0) or one per frame
            n_lsl = _U32.unpack_from(data, off)[0]
            if n_lsl not in (0, n):
                raise FileFormatError(f"frame message has {n_lsl} LSL time stamps for {n} frames")
            lsl = np.frombuffer(data, "<f8", n_lsl, off + 4) if n_lsl else None
            off += 4 + 8 * n_lsl
        if off < len(data):  # format 3: the jaw gaps, none (0) or one per frame
            n_jaw = _U32.unpack_from(data, off)[0]
            if n_jaw not in (0, n):
                raise FileFormatError(f"frame message has {n_jaw} jaw gaps for {n} frames")
            if n_jaw:
                um = np.frombuffer(data, "<i4", n_jaw, off + 4)
                jaw = np.where(um >= 0, um / 1000.0, np.nan)
            off += 4 + 4 * n_jaw
    except (struct.error, ValueError) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"frame message is malformed ({exc})") from None
    if n_dev != n or n_host != n or n_counts != size or off != len(data):
        raise FileFormatError("frame message array lengths do not agree")
    return FrameBlock(info, counts.reshape(n, rows, cols, channels).astype(np.int16, copy=False),
                      seq.astype(np.uint32, copy=False), dev.astype(np.uint64, copy=False),
                      host.astype(np.float64, copy=False), jaw,
                      lsl_time_s=None if lsl is None else lsl.astype(np.float64, copy=False))


def frame_schema_of(data: bytes | memoryview) -> str:
    """The schema text that describes a frame message's bytes: format 3's, or format 1's or 2's
    when it ends after its counts or its LSL time stamps (a log written before)."""
    try:
        rows, cols, channels, n = _FRAME_HEAD.unpack_from(data, 0)
        v1_size = _FRAME_HEAD.size + 20 * n + 12 + 2 * n * rows * cols * channels
        if len(data) == v1_size:
            return FRAME_SCHEMA_V1
        n_lsl = _U32.unpack_from(data, v1_size)[0]
    except struct.error:
        return FRAME_SCHEMA
    return FRAME_SCHEMA_V2 if len(data) == v1_size + 4 + 8 * n_lsl else FRAME_SCHEMA


def decode_event(data: bytes | memoryview) -> tuple[str, str, dict[str, Any]] | None:
    """``(kind, text, other fields)`` of an event message; None if it is not a JSON object."""
    try:
        ev = json.loads(bytes(data))
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(ev, dict):
        return None
    ev.pop("time_s", None)
    return str(ev.pop("kind", "")), str(ev.pop("text", "")), ev


def event_bytes(kind: str, text: str, time_s: float, data: Mapping[str, Any]) -> bytes:
    """One event message: strict JSON (NaN and infinities become null) so any JSON reader takes it."""
    payload = {"kind": str(kind), "text": str(text), "time_s": time_s, **data}
    return json.dumps(_json_safe(payload), allow_nan=False).encode()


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


# ---------------------------------------------------------------- device metadata

def device_metadata(info: DeviceInfo) -> dict[str, str]:
    """``DeviceInfo`` as MCAP metadata (``devices.device_codec``'s text form: exact round trip)."""
    return device_codec.to_text(info)


def device_from_metadata(meta: Mapping[str, str]) -> DeviceInfo:
    """The device a log describes; a log written before issue 24 (``channels``, a JSON
    ``volts_per_count``) reads too."""
    try:
        return device_codec.from_text(meta)
    except InvalidValueError as exc:
        raise FileFormatError(f"device metadata is malformed ({exc})") from None


def link_counters(stats: SourceStats) -> dict[str, int]:
    """The source's counters a log's summary keeps (every field of ``SourceStats`` but ``frames``)."""
    return {f.name: int(getattr(stats, f.name)) for f in dataclasses.fields(SourceStats) if f.name != "frames"}


def stats_from_summary(frames: int, meta) -> SourceStats:
    """``SourceStats`` from a summary record; a counter an older log lacks is 0."""
    return SourceStats(frames, **{name: int(meta.get(name) or 0) for name in link_counters(SourceStats())})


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


def find_gaps(time_s: np.ndarray, rate_hz: float, previous_s: float | None = None) -> list[Gap]:
    """Gaps in a run of frames (vectorised): consecutive frames more than 1.5 periods apart.

    Time, not the sequence number, decides: protocol v1 numbers every packet
    (HELLO and STATUS too), so a sequence step above one need not be a lost
    frame. ``previous_s`` is the time of the frame before the run, if any.
    """
    t = np.asarray(time_s, dtype=np.float64)
    if previous_s is not None:
        t = np.concatenate([[previous_s], t])
    if len(t) < 2:
        return []
    period = 1.0 / rate_hz
    dt = np.diff(t)
    idx = np.flatnonzero(dt > 1.5 * period)
    missing = np.rint(dt[idx] / period).astype(np.int64) - 1
    return [Gap(round(float(t[i]) + period, 9), round(float(dt[i]) - period, 9), int(m))
            for i, m in zip(idx, missing, strict=True)]


class GapCounter:
    """Gaps of a stream fed run by run: all counted, the first ``GAP_LIST_LIMIT`` listed."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.gaps: list[Gap] = []
        self.count = 0
        self.missing_frames = 0
        self.last_s: float | None = None

    def feed(self, time_s: np.ndarray) -> None:
        if len(time_s) == 0:
            return
        new = find_gaps(time_s, self.rate_hz, self.last_s)
        self.count += len(new)
        self.missing_frames += sum(g.missing_frames for g in new)
        self.gaps.extend(new[: max(GAP_LIST_LIMIT - len(self.gaps), 0)])
        self.last_s = float(time_s[-1])
