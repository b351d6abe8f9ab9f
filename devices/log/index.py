"""Where everything is in a log: its index, read from the MCAP summary with the ``mcap`` library.

``read_index`` checks the footer and the summary's CRC, then reads the summary's
records (the ``mcap`` library's record classes parse each; the chunk indexes are
unpacked straight into a ``ChunkTable``). A log without a usable summary (cut short
by a crash, or damaged) is indexed by ``devices.log.recovery.scan`` instead, which
fills the same ``LogIndex``.
"""

from __future__ import annotations

import io
import struct
import zlib
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Attachment as McapAttachment
from mcap.records import (
    AttachmentIndex,
    Channel,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from devices.log.format import EVENTS_TOPIC, Attachment
from devices.log.poses import POSES_TOPIC

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x06, 0x07, 0x09, 0x0C, 0x0F
OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA_INDEX = 0x08, 0x0A, 0x0B, 0x0D
RECORD_HEAD = struct.Struct("<BQ")
FOOTER_BYTES = 9 + 20
DATA_END_BYTES = 9 + 4
_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start, end time; chunk offset, length; index map bytes
_MAP_ENTRY_BYTES = 10  # channel id (uint16), message index offset (uint64)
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


_HAS_EVENTS, _HAS_POSES, _LOOSE = 1, 2, 4


class ChunkTable:
    """The chunks of a log as columns of 8-byte numbers, not an object each; a ``ChunkRef`` is
    made when one is asked for. A 10-hour log has 72,000 chunks: their ChunkRefs, with the
    ``mcap`` library's summary objects they were read from, held 60 MB of a 10-hour analysis."""

    __slots__ = ("_offset", "_length", "_start_ns", "_end_ns", "_flags")

    def __init__(self) -> None:
        self._offset, self._length = array("Q"), array("Q")
        self._start_ns, self._end_ns = array("Q"), array("Q")
        self._flags = array("B")

    def add(self, offset: int, length: int, start_ns: int, end_ns: int, has_events: bool = True,
            has_poses: bool = True, loose: bool = False) -> None:
        self._offset.append(offset)
        self._length.append(length)
        self._start_ns.append(start_ns)
        self._end_ns.append(end_ns)
        self._flags.append(has_events * _HAS_EVENTS | has_poses * _HAS_POSES | loose * _LOOSE)

    def append(self, ref: ChunkRef) -> None:
        self.add(ref.offset, ref.length, ref.start_ns, ref.end_ns, ref.has_events, ref.has_poses, ref.loose)

    def __len__(self) -> int:
        return len(self._offset)

    def __getitem__(self, i: int) -> ChunkRef:
        f = self._flags[i]
        return ChunkRef(self._offset[i], self._length[i], self._start_ns[i], self._end_ns[i],
                        bool(f & _HAS_EVENTS), bool(f & _HAS_POSES), bool(f & _LOOSE))

    def __iter__(self) -> Iterator[ChunkRef]:
        return (self[i] for i in range(len(self)))

    def start_ns(self) -> np.ndarray:
        """Each chunk's first message time (a read-only int64 view)."""
        return np.frombuffer(self._start_ns, np.int64) if len(self) else np.empty(0, np.int64)

    def in_time_order(self) -> ChunkTable:
        """The chunks by (first message time, offset): itself when they are in that order already."""
        n = len(self)
        if n < 2:
            return self
        start = np.frombuffer(self._start_ns, np.uint64)
        off = np.frombuffer(self._offset, np.uint64)
        order = np.lexsort((off, start))
        if np.array_equal(order, np.arange(n)):
            return self
        out = ChunkTable()
        for name in self.__slots__:
            col = getattr(self, name)
            getattr(out, name).frombytes(np.frombuffer(col, np.uint8 if col.typecode == "B" else np.uint64)[order].tobytes())
        return out


@dataclass
class LogIndex:
    """What a log holds and where: what the reader needs to open, read and check it."""

    closed: bool = False  # a footer and a summary whose CRC checks: the writer closed the file
    header: Header | None = None
    chunks: ChunkTable = field(default_factory=ChunkTable)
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


def read_index(mm) -> LogIndex | None:
    """The index of a closed log from its summary; None when it has no summary that checks out."""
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
        index.header = parse(Header, record_at(mm, len(MAGIC), OP_HEADER))
        summary = _summary_records(mm, summary_start, foot)
    except READ_ERRORS:  # a summary that checked out but does not parse: scan instead
        return None
    end = summary_start - DATA_END_BYTES
    try:
        index.data_crc = struct.unpack_from("<I", record_at(mm, end, OP_DATA_END, DATA_END_BYTES))[0]
        index.data_end = end
    except (ValueError, struct.error):
        index.problems.append("no DataEnd record before the summary")
    for schema in summary.get(OP_SCHEMA, ()):
        index.schemas.setdefault(schema.id, schema)
    for channel in summary.get(OP_CHANNEL, ()):
        index.channels.setdefault(channel.id, channel)
    index.statistics = next(iter(summary.get(OP_STATISTICS, ())), None)
    try:
        _chunk_indexes(mm, summary.get(OP_CHUNK_INDEX, ()), index)
    except READ_ERRORS:
        return None
    for mi in summary.get(OP_METADATA_INDEX, ()):
        try:
            meta = parse(Metadata, record_at(mm, mi.offset, OP_METADATA, mi.length))
            index.metadata.setdefault(meta.name, dict(meta.metadata))
        except READ_ERRORS:
            index.problems.append(f"metadata {mi.name!r} at byte {mi.offset} is damaged")
    for ai in summary.get(OP_ATTACHMENT_INDEX, ()):
        try:
            att = attachment_from(record_at(mm, ai.offset, OP_ATTACHMENT, ai.length))
            index.attachments.setdefault(att.name, att)
        except READ_ERRORS:
            index.problems.append(f"attachment {ai.name!r} at byte {ai.offset} is damaged (not used)")
    return index


def _summary_records(mm, start: int, end: int) -> dict[int, list]:
    """The summary section's records by opcode, each parsed by the ``mcap`` library, except the
    chunk indexes (their bodies' offsets and lengths, in pairs, for ``_chunk_indexes``). Raises
    on a record that does not fit or does not parse."""
    kinds = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_STATISTICS: Statistics,
             OP_METADATA_INDEX: MetadataIndex, OP_ATTACHMENT_INDEX: AttachmentIndex}
    out: dict[int, list] = {}
    off = start
    while off < end:
        op, n = RECORD_HEAD.unpack_from(mm, off)
        if off + 9 + n > end:
            raise ValueError(f"summary record at byte {off} runs past the footer")
        if op == OP_CHUNK_INDEX:  # 8 bytes a chunk until unpacked, not a tuple
            out.setdefault(op, array("Q")).extend((off + 9, n))
        elif op in kinds:
            out.setdefault(op, []).append(parse(kinds[op], memoryview(mm)[off + 9:off + 9 + n]))
        off += 9 + n
    return out


def _chunk_indexes(mm, bodies, index: LogIndex) -> None:
    """The chunk index records (body offset and length pairs) into ``index.chunks``, with which of them
    hold events and poses (a chunk index that names no channel may hold anything)."""
    events = {cid for cid, ch in index.channels.items() if ch.topic == EVENTS_TOPIC}
    poses = {cid for cid, ch in index.channels.items() if ch.topic == POSES_TOPIC}
    head = _CHUNK_INDEX_HEAD.size
    for k in range(0, len(bodies), 2):
        body, n = bodies[k], bodies[k + 1]
        start_ns, end_ns, offset, length, map_bytes = _CHUNK_INDEX_HEAD.unpack_from(mm, body)
        if head + map_bytes > n or map_bytes % _MAP_ENTRY_BYTES:
            raise ValueError(f"chunk index at byte {body - 9} is damaged")
        ids = {struct.unpack_from("<H", mm, at)[0]
               for at in range(body + head, body + head + map_bytes, _MAP_ENTRY_BYTES)}
        index.chunks.add(offset, length, start_ns, end_ns, not ids or bool(events & ids),
                         not ids or bool(poses & ids))


__all__ = ["ChunkRef", "ChunkTable", "LogIndex", "parse", "read_index", "record_at"]
