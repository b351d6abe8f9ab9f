"""The recovery scan: index a log that has no usable summary, record by record.

A log cut short by a crash (kill -9, power loss) has no footer, and a damaged
one may have a summary that no longer checks. ``scan`` walks the data section
from the magic on and fills a ``LogIndex``: the header, schemas, channels,
metadata, attachments (CRC-checked) and where each chunk or run of loose
messages lies. A record that is not plausible (an unknown opcode, a length
that runs past the end or disagrees with its fields) means damage or the torn
end of the file: the scan then searches forward for the next record whose
structure checks, and records the bytes it passed over; if none follows, the
file was cut there (``torn_at``), and a chunk whose header survived says
which time span it held (``torn_chunk``). Chunk contents are checked (CRC)
when they are read, not here.
"""

from __future__ import annotations

import struct

from mcap.records import Channel, Header, Metadata, Schema

from devices.log.index import (
    MAX_RECORD_BYTES,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    READ_ERRORS,
    RECORD_HEAD,
    ChunkRef,
    LogIndex,
    attachment_from,
    parse,
)

_KNOWN_OPS = frozenset(range(0x01, 0x10))
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_MSG_HEAD = struct.Struct("<HIQQ")
_LOOSE_RUN_BYTES = 256 * 1024
_RESYNC_OPS = (OP_CHUNK, OP_METADATA, OP_DATA_END, OP_MESSAGE_INDEX)


def chunk_header(mm, off: int, length: int | None) -> ChunkRef | None:
    """The chunk record at ``off`` if its header is self-consistent (``length`` None: maybe torn)."""
    body = off + 9
    try:
        start, end, usize, _crc, clen_name = _CHUNK_HEAD.unpack_from(mm, body)
        if clen_name > 4 or start > end or usize > MAX_RECORD_BYTES:
            return None
        name = bytes(mm[body + _CHUNK_HEAD.size:body + _CHUNK_HEAD.size + clen_name])
        if name not in _COMPRESSIONS:
            return None
        (csize,) = struct.unpack_from("<Q", mm, body + _CHUNK_HEAD.size + clen_name)
    except struct.error:
        return None
    need = _CHUNK_HEAD.size + clen_name + 8 + csize
    if length is not None and need != length:
        return None
    if name == b"" and csize != usize:
        return None
    return ChunkRef(off, 9 + need, start, end)


def _plausible(mm, off: int) -> tuple[int, int] | None:
    """``(opcode, length)`` of a whole, self-consistent record at ``off``, else None."""
    size = len(mm)
    if off + 9 > size:
        return None
    op, n = RECORD_HEAD.unpack_from(mm, off)
    if not (op in _KNOWN_OPS or op >= 0x80) or n > MAX_RECORD_BYTES or off + 9 + n > size:
        return None
    body = off + 9
    try:
        if op == OP_CHUNK:
            return (op, n) if chunk_header(mm, off, n) is not None else None
        if op == OP_METADATA:  # a name (never empty) and a map whose lengths add up
            (name_len,) = struct.unpack_from("<I", mm, body)
            (map_len,) = struct.unpack_from("<I", mm, body + 4 + name_len)
            if not (0 < name_len <= 1024 and 4 + name_len + 4 + map_len == n):
                return None
            bytes(mm[body + 4:body + 4 + name_len]).decode("utf-8")
            return op, n
        if op == OP_MESSAGE_INDEX:  # at least one (time, offset) entry
            (rec_len,) = struct.unpack_from("<I", mm, body + 2)
            return (op, n) if rec_len >= 16 and rec_len % 16 == 0 and 6 + rec_len == n else None
        if op == OP_DATA_END:  # followed by the summary or the footer
            if n != 4:
                return None
            after = off + 13
            return (op, n) if after == size or _plausible(mm, after) is not None else None
        if op == OP_FOOTER:
            return (op, n) if n == 20 else None
        if op == OP_MESSAGE:
            return (op, n) if n >= _MSG_HEAD.size else None
    except (struct.error, UnicodeDecodeError):
        return None
    return op, n


def _resync(mm, start: int) -> int | None:
    """The first offset at or after ``start`` where a record of a resync kind checks out."""
    best = None
    for op in _RESYNC_OPS:
        p = start
        needle = bytes((op,))
        while True:
            p = mm.find(needle, p, best if best is not None else len(mm))
            if p < 0:
                break
            if _plausible(mm, p) is not None:
                best = p
                break
            p += 1
    return best


def scan(mm, index: LogIndex | None = None) -> LogIndex:
    """Index the data section of ``mm`` (an MCAP file's bytes) by walking its records."""
    index = index if index is not None else LogIndex()
    size = len(mm)
    off = 8
    run: list[int] = []  # [first offset, end offset, start ns, end ns] of loose messages
    while off < size:
        rec = _plausible(mm, off)
        if rec is None:
            _close_run(index, run)
            nxt = _resync(mm, off + 1)
            if nxt is None:
                index.torn_at = off
                if off + 9 <= size and mm[off] == OP_CHUNK:
                    index.torn_chunk = chunk_header(mm, off, None)
                break
            index.skipped.append((off, nxt, chunk_header(mm, off, None) if mm[off] == OP_CHUNK else None))
            off = nxt
            continue
        op, n = rec
        body = memoryview(mm)[off + 9:off + 9 + n]
        try:
            if op == OP_MESSAGE:
                _, _seq, log_ns, _pub = _MSG_HEAD.unpack_from(body)
                if run and off == run[1] and run[1] - run[0] < _LOOSE_RUN_BYTES:
                    run[1], run[2], run[3] = off + 9 + n, min(run[2], log_ns), max(run[3], log_ns)
                else:
                    _close_run(index, run)
                    run[:] = [off, off + 9 + n, log_ns, log_ns]
                off += 9 + n
                continue
            _close_run(index, run)
            if op == OP_CHUNK:
                ref = chunk_header(mm, off, n)
                index.chunks.append(ref)
            elif op == OP_HEADER:
                index.header = parse(Header, body)
            elif op == OP_SCHEMA:
                schema = parse(Schema, body)
                index.schemas.setdefault(schema.id, schema)
            elif op == OP_CHANNEL:
                channel = parse(Channel, body)
                index.channels.setdefault(channel.id, channel)
            elif op == OP_METADATA:
                meta = parse(Metadata, body)
                index.metadata.setdefault(meta.name, dict(meta.metadata))
            elif op == OP_ATTACHMENT:
                try:
                    att = attachment_from(body)
                    index.attachments.setdefault(att.name, att)
                except READ_ERRORS:
                    index.problems.append(f"an attachment at byte {off} is damaged (not used)")
            elif op == OP_DATA_END:
                index.data_end = off
                index.data_crc = struct.unpack_from("<I", body)[0]
                break  # what follows is the summary, which did not check out, and the footer
            elif op == OP_FOOTER:
                break
        except READ_ERRORS:
            index.problems.append(f"a record at byte {off} (opcode {op:#04x}) is damaged")
        finally:
            body.release()
        off += 9 + n
    _close_run(index, run)
    return index


def _close_run(index: LogIndex, run: list[int]) -> None:
    if run:
        index.chunks.append(ChunkRef(run[0], run[1] - run[0], run[2], run[3], loose=True))
        run.clear()
