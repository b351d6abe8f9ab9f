"""Reading one chunk of a log: its records through the ``mcap`` library, its frames without copies.

``read_records`` returns the records of a chunk (``breakup_chunk`` with the
chunk's CRC checked) or of a run of loose messages; ``decode_chunk`` turns
them into frames and events. A damaged chunk raises ``DamagedChunk``, which
says why in one line.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from devices.errors import FileFormatError
from devices.log.format import (
    EVENTS_CHANNEL_ID,
    EVENTS_TOPIC,
    FRAME_SCHEMA_NAME,
    FRAMES_CHANNEL_ID,
    FRAMES_TOPIC,
    LogEvent,
    decode_event,
    decode_frames,
)
from devices.log.index import (
    MAX_RECORD_BYTES,
    OP_CHANNEL,
    OP_CHUNK,
    OP_MESSAGE,
    OP_SCHEMA,
    READ_ERRORS,
    RECORD_HEAD,
    ChunkRef,
    LogIndex,
    parse,
    record_at,
)
from devices.log.poses import (
    POSES_CHANNEL_ID,
    POSES_TOPIC,
    PoseRecord,
    decode_pose,
    is_pose_message,
)
from devices.types import DeviceInfo, FrameBlock

try:
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = ValueError


class DamagedChunk(ValueError):
    """A chunk that cannot be read as written (CRC mismatch, bad compression, bad records)."""


@dataclass(frozen=True)
class ChunkFrames:
    """The frames and events of one chunk, decoded; times are seconds since the log's first frame."""

    block: FrameBlock | None
    time_s: np.ndarray
    first_frame: int  # the MCAP sequence of its first frame message: the frame's index in the log
    events: tuple[LogEvent, ...]
    messages: tuple[tuple[int, int], ...]  # (sequence, frames) of each frame message, in time order
    time_ns: np.ndarray  # each frame's log time (Unix ns)


def read_records(mm, ref: ChunkRef, at: int | None = None) -> list:
    """The Schema, Channel and Message records of ``ref``; DamagedChunk if they cannot be read.

    ``mm`` holds the file (``at`` None: the records are at ``ref.offset``) or only the chunk's
    bytes, read from the file (``at`` 0)."""
    off = ref.offset if at is None else at
    try:
        if ref.loose:
            return _loose_records(mm, off, off + ref.length)
        chunk = parse(Chunk, record_at(mm, off, OP_CHUNK, ref.length))
        if chunk.uncompressed_size > MAX_RECORD_BYTES:
            raise DamagedChunk(f"chunk at byte {ref.offset} claims {chunk.uncompressed_size} bytes")
        return breakup_chunk(chunk, validate_crc=True)
    except DamagedChunk:
        raise
    except (McapError, ZstdError, *READ_ERRORS) as exc:
        why = "CRC mismatch" if "crc" in str(exc).lower() else " ".join(str(exc).split())[:80]
        raise DamagedChunk(f"chunk at byte {ref.offset} is damaged ({why or type(exc).__name__})") from None


def _loose_records(mm, off: int, end: int) -> list:
    out = []
    while off < end:
        op, n = RECORD_HEAD.unpack_from(mm, off)
        body = bytes(mm[off + 9:off + 9 + n])
        if op == OP_MESSAGE:
            out.append(Message.read(ReadDataStream(io.BytesIO(body)), n))
        elif op == OP_CHANNEL:
            out.append(parse(Channel, body))
        elif op == OP_SCHEMA:
            out.append(parse(Schema, body))
        off += 9 + n
    return out


def decode_chunk(records: list, index: LogIndex, info: DeviceInfo, first_ns: int) -> ChunkFrames:
    """Frames (in log-time order) and events of a chunk's records; DamagedChunk on bad messages."""
    frames: list[Message] = []
    events: list[LogEvent] = []
    for r in records:
        if isinstance(r, Schema):
            index.schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            index.channels.setdefault(r.id, r)
        elif isinstance(r, Message):
            topic = message_topic(index, r, info)
            if topic == FRAMES_TOPIC:
                frames.append(r)
            elif topic == EVENTS_TOPIC:
                ev = decode_event(r.data)
                if ev is not None:
                    kind, text, data = ev
                    events.append(LogEvent((r.log_time - first_ns) / 1e9, kind, text, data))
    frames.sort(key=lambda m: m.log_time)
    blocks, times = [], []
    try:
        for m in frames:
            blk = decode_frames(m.data, info)
            blocks.append(blk)
            dev = blk.device_time_us.astype(np.int64)
            times.append(m.log_time + (dev - dev[0]) * 1000 if len(dev) else dev)
    except FileFormatError as exc:
        raise DamagedChunk(str(exc)) from None
    messages = tuple((m.sequence, len(b)) for m, b in zip(frames, blocks, strict=True))
    if not any(len(b) for b in blocks):
        empty = np.empty(0, np.int64)
        return ChunkFrames(None, empty.astype(np.float64), 0, tuple(events), messages, empty)
    block = FrameBlock.concatenate(blocks) if len(blocks) > 1 else blocks[0]
    t_ns = np.concatenate(times)
    return ChunkFrames(block, (t_ns - first_ns) / 1e9, frames[0].sequence, tuple(events), messages,
                       t_ns)


def message_topic(index: LogIndex, message: Message, info: DeviceInfo) -> str | None:
    """The topic of a message's channel; for a channel whose record was lost, what its bytes are."""
    channel = index.channels.get(message.channel_id)
    if channel is not None:
        schema = index.schemas.get(channel.schema_id)
        if channel.topic == FRAMES_TOPIC or (schema is not None and schema.name == FRAME_SCHEMA_NAME):
            return FRAMES_TOPIC
        return channel.topic
    try:
        decode_frames(message.data, info)
        return FRAMES_TOPIC
    except FileFormatError:
        pass
    if is_pose_message(message.data):
        return POSES_TOPIC
    if decode_event(message.data) is not None:
        return EVENTS_TOPIC
    return {FRAMES_CHANNEL_ID: FRAMES_TOPIC, EVENTS_CHANNEL_ID: EVENTS_TOPIC,
            POSES_CHANNEL_ID: POSES_TOPIC}.get(message.channel_id)


def decode_poses(records: list, index: LogIndex, info: DeviceInfo) -> list[PoseRecord]:
    """The tool poses among a chunk's records (a message that is not one is passed over)."""
    out = []
    for r in records:
        if isinstance(r, Schema):
            index.schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            index.channels.setdefault(r.id, r)
        elif isinstance(r, Message) and message_topic(index, r, info) == POSES_TOPIC:
            pose = decode_pose(r.data)
            if pose is not None:
                out.append(pose)
    return out


