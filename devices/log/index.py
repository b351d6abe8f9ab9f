"""Where everything is in a log: its index, read from the MCAP summary with the ``mcap`` library.

``read_index`` checks the footer and the summary's CRC, then reads the chunk
indexes, channels, schemas, statistics, metadata and attachments through
``mcap.reader.SeekingReader``. A log without a usable summary (cut short by a
crash, or damaged) is indexed by ``devices.log.recovery.scan`` instead, which
fills the same ``LogIndex``.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Attachment as McapAttachment
from mcap.records import Channel, Header, Metadata, Schema, Statistics

from devices.log.format import EVENTS_TOPIC, Attachment
from devices.log.poses import POSES_TOPIC

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x06, 0x07, 0x09, 0x0C, 0x0F
RECORD_HEAD = struct.Struct("<BQ")
FOOTER_BYTES = 9 + 20
DATA_END_BYTES = 9 + 4
MAX_RECORD_BYTES = 1 << 30  # refuse to read anything larger (a damaged length field)
# what any one of these may raise on damaged bytes
READ_ERRORS = (struct.error, ValueError, UnicodeDecodeError, IndexError, KeyError, OverflowError,
               TypeError, MemoryError, EOFError, RuntimeError,
               McapError)  # the library's EndOfFile: a damaged record body shorter than its fields


@dataclass(frozen=True)
class ChunkRef:
    """One piece of the data section that holds messages."""

    offset: int  # byte offset of the chunk record (or of the first of a run of loose messages)
    length: int  # bytes of the whole record(s)
    start_ns: int  # log time of its first and last message, as its header or index says
    end_ns: int
    has_events: bool = True  # False when the index says it holds no event message
    has_poses: bool = True  # False when the index says it holds no tool pose
    loose: bool = False  # a run of messages written outside chunks (an unchunked writer)


@dataclass
class LogIndex:
    """What a log holds and where: what the reader needs to open, read and check it."""

    closed: bool = False  # a footer and a summary whose CRC checks: the writer closed the file
    header: Header | None = None
    chunks: list[ChunkRef] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, Attachment] = field(default_factory=dict)
    statistics: Statistics | None = None
    data_end: int | None = None  # offset of the DataEnd record
    data_crc: int = 0  # the data section's CRC as written (0: the writer did not compute it)
    torn_at: int | None = None  # where the file was found cut short (None: it ends on a whole record)
    torn_chunk: ChunkRef | None = None  # the header of a chunk cut by the end of the file
    # damaged byte ranges the scan passed over: (start, end, the chunk header there if it survived)
    skipped: list[tuple[int, int, ChunkRef | None]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # one line each, for `palpate info`

    def topic(self, channel_id: int) -> str | None:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else None


def parse(record_type, body: bytes | memoryview):
    """One record body parsed by the ``mcap`` library's record class."""
    return record_type.read(ReadDataStream(io.BytesIO(bytes(body))))


def record_at(mm, off: int, opcode: int, length: int | None = None) -> memoryview:
    """The body of the record ``opcode`` at ``off``; ValueError if another or one that does not fit."""
    op, n = RECORD_HEAD.unpack_from(mm, off)
    if op != opcode or off + 9 + n > len(mm) or (length is not None and n + 9 != length):
        raise ValueError(f"no record {opcode:#04x} at byte {off}")
    return memoryview(mm)[off + 9:off + 9 + n]


def attachment_from(body: memoryview) -> Attachment:
    """An attachment record's body, its CRC checked (the mcap library skips it)."""
    if len(body) < 4:
        raise ValueError("attachment too short")
    (crc,) = struct.unpack_from("<I", body, len(body) - 4)
    if crc and zlib.crc32(body[:-4]) != crc:
        raise ValueError("CRC mismatch")
    att = parse(McapAttachment, body)
    return Attachment(att.name, att.media_type, bytes(att.data), att.log_time, att.create_time)


def read_index(mm, fh) -> LogIndex | None:
    """The index of a closed log from its summary; None when it has no summary that checks out."""
    from mcap.reader import SeekingReader

    size = len(mm)
    foot = size - len(MAGIC) - FOOTER_BYTES
    if foot < len(MAGIC) or mm[size - len(MAGIC):] != MAGIC:
        return None
    try:
        op, n, summary_start, _offsets, summary_crc = struct.unpack_from("<BQQQI", mm, foot)
    except struct.error:
        return None
    if op != OP_FOOTER or n != 20 or not (len(MAGIC) < summary_start < foot):
        return None
    if summary_crc and zlib.crc32(memoryview(mm)[summary_start:size - len(MAGIC) - 4]) != summary_crc:
        return None
    index = LogIndex(closed=True)
    try:
        fh.seek(0)
        reader = SeekingReader(fh, record_size_limit=MAX_RECORD_BYTES)
        summary = reader.get_summary()
        index.header = reader.get_header()
    except Exception:  # noqa: BLE001 - any failure of a summary that checked out: scan instead
        return None
    if summary is None:
        return None
    index.schemas, index.channels = dict(summary.schemas), dict(summary.channels)
    index.statistics = summary.statistics
    end = summary_start - DATA_END_BYTES
    try:
        index.data_crc = struct.unpack_from("<I", record_at(mm, end, OP_DATA_END, DATA_END_BYTES))[0]
        index.data_end = end
    except (ValueError, struct.error):
        index.problems.append("no DataEnd record before the summary")
    events = {cid for cid, ch in index.channels.items() if ch.topic == EVENTS_TOPIC}
    poses = {cid for cid, ch in index.channels.items() if ch.topic == POSES_TOPIC}
    for ci in summary.chunk_indexes:
        has_events = not ci.message_index_offsets or bool(events & set(ci.message_index_offsets))
        has_poses = not ci.message_index_offsets or bool(poses & set(ci.message_index_offsets))
        index.chunks.append(ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time,
                                     ci.message_end_time, has_events, has_poses=has_poses))
    for mi in summary.metadata_indexes:
        try:
            meta = parse(Metadata, record_at(mm, mi.offset, OP_METADATA, mi.length))
            index.metadata.setdefault(meta.name, dict(meta.metadata))
        except READ_ERRORS:
            index.problems.append(f"metadata {mi.name!r} at byte {mi.offset} is damaged")
    for ai in summary.attachment_indexes:
        try:
            att = attachment_from(record_at(mm, ai.offset, OP_ATTACHMENT, ai.length))
            index.attachments.setdefault(att.name, att)
        except READ_ERRORS:
            index.problems.append(f"attachment {ai.name!r} at byte {ai.offset} is damaged (not used)")
    return index


__all__ = ["ChunkRef", "LogIndex", "parse", "read_index", "record_at"]
