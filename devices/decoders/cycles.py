"""A frame cycle's packets, encoded once: what the emulator stamps with sequence numbers, times and checksums.

Every wire format puts the same few changing bytes (a sequence number, a time,
a checksum over them) around a frame's values, which repeat with the cycle
(``devices.frame_cycle``). Each class here encodes a table of frames once, in
the pieces that never change, and ``frames(rows, seqs, device_time_us)`` gives
the same bytes as the format's encoder gives for ``counts[rows]`` (the tests
hold them equal byte for byte), at the cost of the changing bytes only. ``seqs``
is the first frame's sequence number (the rest follow it) or one per frame (the
emulator's protocol v1 stream numbers its JAW packets between frames too):

- protocol v1 (``V1Cycle``): COBS works run by run between zero bytes, so the
  payload's runs from its first zero to its last are encoded once; the header
  and the part before the first zero, and the part after the last zero with the
  CRC-32, are encoded per frame. The CRC of header + payload comes from the
  payload's own CRC (``checksums.TailChecksum``), not a pass over the payload.
- text (``TextCycle``): lines after a frame's first are fixed; the first line's
  values are, after its leading seq or time; its line checksum likewise.
- binary (``BinaryCycle``): sync and header per frame, the values fixed, the
  checksum over both from the values' own.

A format without one of these (a new decoder) is served by ``ReencodedCycle``,
which encodes the frames each time as before.
"""

from __future__ import annotations

import struct

import numpy as np
from cobs import cobs

from devices.decoders.checksums import TailChecksum
from devices.protocol import _CRC, _HEADER, KIND_FRAME, MAGIC, SEQ_MODULUS, VERSION

TEXT_CHUNK_FRAMES = 64  # a text cycle's frames turned into strings this many at a time (numpy strings are wide)


def sequence_numbers(seqs, n: int) -> list[int]:
    """Each of ``n`` frames' sequence number: ``seqs`` the first one's (the rest follow) or one per frame."""
    if isinstance(seqs, int | np.integer):
        return list(range(int(seqs), int(seqs) + n))
    if len(seqs) != n:
        raise ValueError(f"{len(seqs)} sequence numbers for {n} frames")
    return [int(q) for q in seqs]


class _Packets:
    """What each cycle here gives: ``frames`` (a list of packets) and ``frames_into`` (appended to a buffer)."""

    def frames(self, rows: np.ndarray, seqs, device_time_us: np.ndarray) -> list[bytes]:
        raise NotImplementedError

    def frames_into(self, out: bytearray, ends: list[int], rows: np.ndarray, seqs, device_time_us: np.ndarray,
                    before: dict[int, bytes] | None = None) -> None:
        """Append the bytes of ``frames(rows, seqs, device_time_us)`` to ``out``, and where each ends to ``ends``;
        ``before``: packets to put before some of them, by position (the emulator's JAWs)."""
        for k, packet in enumerate(self.frames(rows, seqs, device_time_us)):
            if before and k in before:
                out += before[k]
                ends.append(len(out))
            out += packet
            ends.append(len(out))


class ReencodedCycle(_Packets):
    """Any encoder's frames of a table, encoded each time they are sent (the fallback, and a live generator's)."""

    def __init__(self, encoder, counts: np.ndarray) -> None:
        self.encoder, self.counts = encoder, counts

    def frames(self, rows: np.ndarray, seqs, device_time_us: np.ndarray) -> list[bytes]:
        seqs = sequence_numbers(seqs, len(rows))
        out: list[bytes] = []
        start = 0
        for i in range(1, len(rows) + 1):  # one encoder call per run of consecutive sequence numbers
            if i == len(rows) or seqs[i] != seqs[i - 1] + 1:
                out += self.encoder.frames(self.counts[rows[start:i]], seqs[start], device_time_us[start:i])
                start = i
        return out


class V1Cycle(_Packets):
    """Protocol v1 FRAME packets of a table of int16 counts (each with its 0x00 delimiter)."""

    def __init__(self, counts: np.ndarray) -> None:
        payloads = np.ascontiguousarray(counts, dtype="<i2").reshape(len(counts), -1).view(np.uint8)
        self.payload_bytes = payloads.shape[1]
        self._crc = TailChecksum("crc32")
        self._crc.add_many(payloads)
        zero = payloads == 0
        has_zero = zero.any(axis=1)
        first = np.argmax(zero, axis=1)
        last = self.payload_bytes - 1 - np.argmax(zero[:, ::-1], axis=1)
        # per frame: the bytes before the first zero, the runs between the first and the last zero
        # (encoded, ending at the last zero), the bytes after the last zero; or, without a zero, all
        self._pieces: list[tuple[bytes, bytes, bytes] | bytes] = []
        for p, z, a, b in zip(payloads, has_zero, first, last, strict=True):
            raw = p.tobytes()
            if not z:
                self._pieces.append(raw)
                continue
            middle = cobs.encode(raw[a + 1:b] + b"\x00")[:-1] if b > a else b""
            self._pieces.append((raw[:a], middle, raw[b + 1:]))

    def frames(self, rows: np.ndarray, seqs, device_time_us: np.ndarray) -> list[bytes]:
        out, ends = bytearray(), []
        self.frames_into(out, ends, rows, seqs, device_time_us)
        return [bytes(out[a:b]) for a, b in zip([0, *ends[:-1]], ends, strict=True)]

    def frames_into(self, out: bytearray, ends: list[int], rows: np.ndarray, seqs, device_time_us: np.ndarray,
                    before: dict[int, bytes] | None = None) -> None:
        """Append each frame's packet to ``out`` piece by piece: its payload is copied once (64x64 at 1 kHz is
        16 MB/s; joining the pieces first, then the batch, copied it three times more)."""
        size = self.payload_bytes
        for k, (i, seq, t) in enumerate(zip(rows.tolist(), sequence_numbers(seqs, len(rows)),
                                            device_time_us.tolist(), strict=True)):
            if before and k in before:
                out += before[k]
                ends.append(len(out))
            head = _HEADER.pack(MAGIC, VERSION, KIND_FRAME, seq % SEQ_MODULUS, t, size)
            crc = _CRC.pack(self._crc.value(head, i))
            piece = self._pieces[i]
            if isinstance(piece, bytes):
                out += cobs.encode(head + piece + crc)
            else:
                first, middle, last = piece
                out += cobs.encode(head + first + b"\x00")[:-1]
                out += middle
                out += cobs.encode(last + crc)
            out += b"\x00"
            ends.append(len(out))


class TextCycle(_Packets):
    """A text board's frames of a table (``devices.decoders.text_encoder.TextEncoder``'s bytes)."""

    def __init__(self, encoder, counts: np.ndarray) -> None:
        self.encoder = encoder
        w = encoder.wire
        self._sep = b"\t" if w.delimiter is None else w.delimiter.encode()
        per = w.values_per_line
        self._check = TailChecksum(w.checksum) if w.checksum != "none" and w.leading else None
        self._first: list[bytes] = []  # the first line's values (after the leading ones), or the whole frame
        self._rest: list[bytes] = []  # the frame's other lines (and the blank line), fixed
        for row in (r for start in range(0, len(counts), TEXT_CHUNK_FRAMES)  # strings of a few frames at once
                    for r in encoder.cells(counts[start:start + TEXT_CHUNK_FRAMES])):
            values = [x.encode() for x in row]
            if not w.terminator:
                self._first.append(self._sep.join(values) + self._sep)
                continue
            lines = [] if w.leading else [encoder.line(self._sep.join(values[:per]))]
            lines += [encoder.line(self._sep.join(values[j * per:(j + 1) * per]))
                      for j in range(1, w.lines_per_frame)]
            if w.blank_between:
                lines.append(w.terminator)
            self._rest.append(b"".join(lines))
            if w.leading:
                first = self._sep.join(values[:per])
                self._first.append(first)
                if self._check is not None:
                    self._check.add(first)

    def frames(self, rows: np.ndarray, seqs, device_time_us: np.ndarray) -> list[bytes]:
        e, w, sep = self.encoder, self.encoder.wire, self._sep
        out = []
        for i, seq, t in zip(rows.tolist(), sequence_numbers(seqs, len(rows)), device_time_us.tolist(), strict=True):
            lead = sep.join(e.lead(kind, seq, int(t)).encode() for kind in w.leading)
            head = lead + sep if w.leading else b""
            if not w.terminator:
                out.append(head + self._first[i])
                continue
            marker = w.marker + b" " + str(seq).encode() + w.terminator if w.marker else b""
            if not w.leading:
                out.append(marker + self._rest[i])
                continue
            check = b"" if self._check is None else e.checksum_text(self._check.value(head, i))
            out.append(marker + w.prefix + head + self._first[i] + check + w.terminator + self._rest[i])
        return out


class BinaryCycle(_Packets):
    """A binary board's frames of a table (``devices.decoders.binary.BinaryEncoder``'s bytes)."""

    def __init__(self, encoder, counts: np.ndarray) -> None:
        self.encoder = encoder
        w = encoder.wire
        payloads = encoder.payloads(counts)
        self._values = [p.tobytes() for p in payloads]
        self._check = None
        self._from = w.checked_from
        if w.checksum != "none":
            self._check = TailChecksum(w.checksum)
            self._check.add_many(payloads.view(np.uint8).reshape(len(payloads), -1))
            self._check_format = struct.Struct(w.order + w._check_code)

    def frames(self, rows: np.ndarray, seqs, device_time_us: np.ndarray) -> list[bytes]:
        e = self.encoder
        out = []
        for i, seq, t in zip(rows.tolist(), sequence_numbers(seqs, len(rows)), device_time_us.tolist(), strict=True):
            head = e.head(seq, int(t))
            body = head + self._values[i]
            if self._check is not None:
                body += self._check_format.pack(self._check.value(head[self._from:], i))
            out.append(body)
        return out
