"""``format = "binary"``: a board that sends fixed binary frames after sync bytes (docs/protocol.md, "Boards").

A frame is, in this order::

    sync | header fields (length, seq, time, skip; any, in the order listed) | values | checksum

``rows * cols * films`` values of ``value_type`` (int8/16/32, uint8/16/32,
float32) in ``byte_order``; the checksum (``sum8``, ``xor8``, ``crc16`` =
CRC-16/CCITT-FALSE, ``crc16-modbus``, ``crc32`` = zlib's) covers the bytes from
``checksum_from`` (``sync``, ``after-sync``, ``values``) to just before it, and is
sent in ``byte_order``. The decoder searches for the sync, takes a frame's
length, and checks the length field, the checksum and (without a checksum) that
the next frame's sync follows; a frame that fails is rejected with its byte
offset and why, and the search resumes one byte after its sync. Bytes before
the first sync (a receiver that joins mid-frame), and a candidate that fails
within the first frame's length of the connection, are skipped and counted apart.
"""

from __future__ import annotations

import struct

import numpy as np

from devices.decoders.base import (
    COMMON_FIELDS,
    LAYOUT_FIELDS,
    BoardEncoder,
    BoardWire,
    FrameDecoder,
)
from devices.decoders.checksums import checksum
from devices.decoders.cycles import BinaryCycle
from devices.toml_schema import ByteString, Integer, Section, Table, TableList, Text, Variant
from devices.types import DeviceInfo

NAME = "binary"
VALUE_TYPES = ("int8", "uint8", "int16", "uint16", "int32", "uint32", "float32")
UINTS = ("uint8", "uint16", "uint32")
CHECKSUMS = {"none": 0, "sum8": 1, "xor8": 1, "crc16": 2, "crc16-modbus": 2, "crc32": 4}
MAX_VALUES = 64 * 64 * 2


def _field(name: str, **fields) -> Table:
    return Table({"field": Text(choices=(name,)), **fields}, closed=True, name=f"a {name} field")


HEADER_FIELD = Variant("field", {
    "length": _field("length", type=Text(choices=UINTS, default="uint16"),
                     covers=Text(choices=("rest", "values", "count", "frame"), default="rest")),
    "seq": _field("seq", type=Text(choices=UINTS, default="uint16")),
    "time": _field("time", type=Text(choices=UINTS, default="uint32"), unit=Text(choices=("us", "ms"), default="us")),
    "skip": _field("skip", bytes=Integer(1, 64)),
})

TABLE = Table({
    "format": Text(choices=(NAME,)),
    **COMMON_FIELDS, **LAYOUT_FIELDS,
    "sync": ByteString(1, 16),
    "value_type": Text(choices=VALUE_TYPES, default="int16"),
    "byte_order": Text(choices=("little", "big"), default="little"),
    "count": Integer(1, MAX_VALUES, default=None),
    "header": TableList(HEADER_FIELD, min_count=0, default=()),
    "checksum": Text(choices=tuple(CHECKSUMS), default="none"),
    "checksum_from": Text(choices=("sync", "after-sync", "values"), default="after-sync"),
}, closed=True, name="[wire] of a binary board")


class BinaryWire(BoardWire):
    """A checked ``[wire]`` section of ``format = "binary"`` for one device: the frame's layout in bytes."""

    name = NAME

    def __init__(self, section: Section, info: DeviceInfo) -> None:
        super().__init__(section, info)
        self.sync = section["sync"]
        order = "<" if section["byte_order"] == "little" else ">"
        self.order = order
        self.dtype = np.dtype(section["value_type"]).newbyteorder(order)
        count = self.layout.values
        if section["count"] is not None and section["count"] != count:
            section.out_of_range("count", f"is {section['count']}, but [device] rows x cols x films = "
                                 f"{info.rows} x {info.cols} x {info.films} = {count} values", section["count"])
        self.count = count
        self.fields: list[tuple[str, int, str, str]] = []  # (field, bytes, struct code, option)
        seen = set()
        for f in section["header"]:
            kind = f["field"]
            if kind in seen and kind != "skip":
                f.where.child("field").out_of_range("appears twice in [wire] header", kind)
            seen.add(kind)
            if kind == "skip":
                self.fields.append((kind, f["bytes"], f"{f['bytes']}x", ""))
            else:
                code = {"uint8": "B", "uint16": "H", "uint32": "I"}[f["type"]]
                option = f.get("covers") or f.get("unit") or ""
                self.fields.append((kind, struct.calcsize(code), code, option))
        self.header_bytes = sum(b for _k, b, _c, _o in self.fields)
        self.values_bytes = count * self.dtype.itemsize
        self.checksum = section["checksum"]
        self.checksum_bytes = CHECKSUMS[self.checksum]
        self.checksum_from = section["checksum_from"]
        self.frame_bytes = len(self.sync) + self.header_bytes + self.values_bytes + self.checksum_bytes
        self._header = struct.Struct(order + "".join(c for _k, _b, c, _o in self.fields))
        self._check_code = {1: "B", 2: "H", 4: "I"}.get(self.checksum_bytes, "")
        self.length_expected = None
        for kind, size, _c, option in self.fields:
            if kind == "length":
                after = self.header_bytes - self._offset_after("length") + self.values_bytes
                expected = {"rest": after, "values": self.values_bytes, "count": count,
                            "frame": self.frame_bytes}[option]
                if expected >= 1 << (8 * size):
                    section.out_of_range("header", f"a {size}-byte length field cannot hold {expected}")
                self.length_expected = expected
        for kind, size, _c, _o in self.fields:
            if kind == "seq":
                self.seq_bits = 8 * size
        if not any(k == "seq" for k, *_ in self.fields):
            self.seq_bits = None
        time = next(((size, option) for kind, size, _c, option in self.fields if kind == "time"), None)
        self.tick_us = None if time is None else (1000.0 if time[1] == "ms" else 1.0)
        self.tick_modulus = None if time is None else 1 << (8 * time[0])

    def _offset_after(self, name: str) -> int:
        """Bytes of the header up to the end of field ``name``."""
        at = 0
        for kind, size, _c, _o in self.fields:
            at += size
            if kind == name:
                return at
        raise KeyError(name)

    @property
    def checked_from(self) -> int:
        """Offset in a frame of the first byte the checksum covers."""
        return {"sync": 0, "after-sync": len(self.sync), "values": len(self.sync) + self.header_bytes}[
            self.checksum_from]

    def decoder(self, info: DeviceInfo) -> BinaryDecoder:
        return BinaryDecoder(self, info)

    def encoder(self, info: DeviceInfo) -> BinaryEncoder:
        return BinaryEncoder(self, info)

    def header_values(self, frame: bytes) -> dict[str, int]:
        values = self._header.unpack_from(frame, len(self.sync))
        named = [k for k, _b, _c, _o in self.fields if k != "skip"]
        return dict(zip(named, values, strict=True))

    def checksum_of(self, frame: bytes) -> tuple[int, int]:
        """(the checksum a frame carries, the one its bytes give)."""
        end = self.frame_bytes - self.checksum_bytes
        (given,) = struct.unpack_from(self.order + self._check_code, frame, end)
        return given, checksum(self.checksum, frame[self.checked_from:end])


class BinaryDecoder(FrameDecoder):
    """Sync, length and checksum checked; every frame that fails is counted with its byte offset."""

    def __init__(self, wire: BinaryWire, info: DeviceInfo) -> None:
        super().__init__(info, wire.layout, seq_bits=wire.seq_bits, tick_us=wire.tick_us,
                         tick_modulus=wire.tick_modulus)
        self.wire = wire
        self._buf = bytearray()
        self._offset = 0  # stream offset of _buf[0]
        self._synced = False  # a good frame seen since the connection opened
        self._next_at = -1  # stream offset right after the last good frame
        self._bad_until = -1  # stream offset up to which a failure counts as the same damaged frame
        self.skipped_start_bytes = 0  # before the first sync (joined mid-frame)
        self.skipped_bytes = 0  # between frames, without a sync

    def _parse(self, data: bytes, host_time_s: float) -> None:
        w = self.wire
        self._buf += data
        buf = self._buf
        pos = 0
        size = w.frame_bytes
        sync = w.sync
        while True:
            i = buf.find(sync, pos)
            if i < 0:
                keep = max(pos, len(buf) - len(sync) + 1)
                self._skip(keep - pos)
                pos = keep
                break
            self._skip(i - pos)
            if len(buf) - i < size:
                pos = i
                break
            at = self._offset + i
            frame = bytes(buf[i:i + size])
            why = self._problem(frame)
            if why is None and w.checksum == "none" and at != self._next_at:
                # no checksum: a frame not right after a good one is believed once the next sync follows it
                if len(buf) - (i + size) < len(sync):
                    pos = i
                    break
                if buf[i + size:i + size + len(sync)] != sync:
                    why = "no sync after it (a false sync in the data, or a damaged frame)"
            if why is not None:
                self._failed(at, why, frame)
                self._skip(1)  # the false (or damaged) sync's first byte
                pos = i + 1
                continue
            head = w.header_values(frame)
            values = np.frombuffer(frame, w.dtype, w.count, len(sync) + w.header_bytes).astype(np.float64)
            self._frame(values, f"frame at byte {at}", seq=head.get("seq"), ticks=head.get("time"))
            self._synced = True
            self._next_at = at + size
            self._bad_until = -1
            pos = i + size
        del buf[:pos]
        self._offset += pos

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        if self._synced:
            self.skipped_bytes += n
        else:
            self.skipped_start_bytes += n

    def _problem(self, frame: bytes) -> str | None:
        w = self.wire
        if w.length_expected is not None:
            got = w.header_values(frame)["length"]
            if got != w.length_expected:
                return f"length field {got}, expected {w.length_expected}"
        if w.checksum != "none":
            given, computed = w.checksum_of(frame)
            if given != computed:
                return f"{w.checksum} mismatch (frame says {given:#x}, its bytes give {computed:#x})"
        return None

    def _failed(self, at: int, why: str, frame: bytes) -> None:
        """A frame that fails; failures within one frame's length of the first are the same damage, and
        within the first frame's length of the connection the tail of a frame we joined in the middle of."""
        if at <= self._bad_until or (not self._synced and at < self.wire.frame_bytes):
            return
        self._bad_until = at + self.wire.frame_bytes - 1
        self.rejects.add(f"frame at byte {at}", why, frame[:24].hex(" "))

    def report(self) -> dict:
        return {"frame_bytes": self.wire.frame_bytes, "skipped_start_bytes": self.skipped_start_bytes,
                "skipped_bytes": self.skipped_bytes}


class BinaryEncoder(BoardEncoder):
    """The frames a binary board with this ``[wire]`` sends: the emulator's and the tests' source of bytes."""

    def payloads(self, counts: np.ndarray) -> np.ndarray:
        """Each frame's values as the wire's type: ``(n, values)``, rounded and saturated if integers."""
        w = self.wire
        values = w.layout.values_of(counts)
        if w.dtype.kind in "iu":
            info = np.iinfo(w.dtype)
            values = np.clip(np.rint(values), info.min, info.max)
        return np.ascontiguousarray(values.astype(w.dtype))

    def head(self, seq: int, device_time_us: int) -> bytes:
        """A frame's sync and header fields (length, sequence number, time)."""
        w = self.wire
        fields = []
        for kind, size, _c, option in w.fields:
            if kind == "length":
                fields.append(w.length_expected)
            elif kind == "seq":
                fields.append(seq % (1 << (8 * size)))
            elif kind == "time":
                ticks = device_time_us // (1000 if option == "ms" else 1)
                fields.append(ticks % (1 << (8 * size)))
        return w.sync + w._header.pack(*fields)

    def frames(self, counts: np.ndarray, first_seq: int, device_time_us: np.ndarray) -> list[bytes]:
        """Each frame's bytes, one item per frame."""
        w = self.wire
        out = []
        for i, payload in enumerate(self.payloads(counts)):
            body = self.head(first_seq + i, int(device_time_us[i])) + payload.tobytes()
            if w.checksum != "none":
                body += struct.pack(w.order + w._check_code, checksum(w.checksum, body[w.checked_from:]))
            out.append(body)
        return out

    def cycle(self, counts: np.ndarray) -> BinaryCycle:
        """The frames of a table of counts, encoded once (``devices.decoders.cycles``)."""
        return BinaryCycle(self, counts)


WIRE = BinaryWire
