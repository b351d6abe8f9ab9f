"""OpenIGTLink framing: the 58-byte header, CRC-64 (ECMA-182) and the bodies Palpate speaks.

Written from the protocol's documents (github openigtlink/OpenIGTLink,
Documents/Protocol: header.md, image.md, sensordata.md, unit.md, string.md,
transform.md, timestamp.md). Header version 1 (protocol 1 and 2): the body is the
content alone, with no extended header or metadata, which every OpenIGTLink
receiver reads (3D Slicer, PLUS, the C++ and Python libraries; a version-3
receiver takes version-1 messages as they are). Every number is big-endian; the
header's CRC is over the body only; the timestamp is seconds since 1970 as 32.32
fixed point.

Pure bytes in, bytes out: no sockets, no threads (``app.igtl_server`` serves them).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from devices.errors import PalpateError

HEADER_SIZE = 58
HEADER_VERSION = 1
MAX_BODY_BYTES = 64 * 1024 * 1024  # a body claiming more is garbage, not a message to wait for
ECMA_182_POLYNOMIAL = 0x42F0E1EBA9EA3693  # x^64 + x^62 + x^57 + ... + x^1 + 1, MSB first
_HEADER = struct.Struct(">H12s20sQQQ")
_IMAGE_HEADER = struct.Struct(">HBBBB3H12f3H3H")
IMAGE_HEADER_SIZE = _IMAGE_HEADER.size  # 72
IMAGE_SCALAR_FLOAT32 = 10
IMAGE_ENDIAN_BIG = 1
IMAGE_COORD_RAS = 1
STRING_ENCODING_UTF8 = 106  # IANA MIBenum; 3 is US-ASCII
STRING_ENCODING_ASCII = 3
MAX_STRING_BYTES = 65535


class IgtlFormatError(PalpateError, ValueError):
    """Bytes that are not an OpenIGTLink message (a bad header, a body of the wrong size)."""


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 56
        for _ in range(8):
            crc = ((crc << 1) ^ ECMA_182_POLYNOMIAL) if crc & (1 << 63) else (crc << 1)
            crc &= 0xFFFFFFFFFFFFFFFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc64(data: bytes, crc: int = 0) -> int:
    """CRC-64 of ``data`` as OpenIGTLink computes it: ECMA-182 polynomial, MSB first, init 0,
    no reflection, no final xor (the "CRC-64/ECMA-182" of CRC catalogues; its check value,
    the CRC of b"123456789", is 0x6C40DF5F0B497347)."""
    table = _CRC_TABLE
    for b in memoryview(data).cast("B"):
        crc = table[b ^ (crc >> 56)] ^ ((crc << 8) & 0xFFFFFFFFFFFFFFFF)
    return crc


def timestamp_field(unix_time_s: float) -> int:
    """Seconds since 1970 as the header's 32.32 fixed point (0: "unused")."""
    if not math.isfinite(unix_time_s) or unix_time_s < 0:
        return 0
    whole = int(unix_time_s)
    frac = int((unix_time_s - whole) * 2 ** 32) & 0xFFFFFFFF
    return ((whole & 0xFFFFFFFF) << 32) | frac


def timestamp_seconds(field: int) -> float:
    """The header's 32.32 fixed point as seconds since 1970 (NaN for 0, "unused")."""
    return float("nan") if field == 0 else (field >> 32) + (field & 0xFFFFFFFF) / 2 ** 32


def _name(text: str, size: int, what: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > size:
        raise ValueError(f"OpenIGTLink {what} {text!r} is longer than {size} characters")
    return raw


@dataclass(frozen=True)
class Header:
    """One message's header, as read."""

    version: int
    type_name: str
    device_name: str
    timestamp: int  # the raw 32.32 field
    body_size: int
    crc: int

    @property
    def timestamp_s(self) -> float:
        return timestamp_seconds(self.timestamp)


def pack_message(type_name: str, device_name: str, body: bytes, *, timestamp: int = 0) -> bytes:
    """Header and body of one version-1 message (``timestamp``: the raw field, ``timestamp_field``)."""
    header = _HEADER.pack(HEADER_VERSION, _name(type_name, 12, "type name"),
                          _name(device_name, 20, "device name"), timestamp, len(body), crc64(body))
    return header + body


def unpack_header(data: bytes) -> Header:
    """The header at the start of ``data``; ``IgtlFormatError`` naming what is wrong."""
    if len(data) < HEADER_SIZE:
        raise IgtlFormatError(f"OpenIGTLink header is {HEADER_SIZE} bytes, got {len(data)}")
    version, type_raw, device_raw, timestamp, body_size, crc = _HEADER.unpack_from(data)
    if version not in (1, 2, 3):
        raise IgtlFormatError(f"OpenIGTLink header version {version} (expected 1, 2 or 3)")
    if body_size > MAX_BODY_BYTES:
        raise IgtlFormatError(f"OpenIGTLink body of {body_size} bytes (more than {MAX_BODY_BYTES})")
    try:
        type_name = type_raw.split(b"\0", 1)[0].decode("ascii")
        device_name = device_raw.split(b"\0", 1)[0].decode("ascii")
    except UnicodeDecodeError:
        raise IgtlFormatError("OpenIGTLink type or device name is not ASCII") from None
    if not type_name or not type_name.isprintable():
        raise IgtlFormatError(f"OpenIGTLink type name {type_raw!r} is not a name")
    return Header(version, type_name, device_name, timestamp, body_size, crc)


class MessageReader:
    """Splits a byte stream into (header, body) messages; a body whose CRC fails is reported, not kept.

    ``feed`` returns the whole messages so far; a header that cannot be one raises
    ``IgtlFormatError`` (the stream has lost its framing: the caller drops the
    connection). ``crc_failures`` counts bodies dropped for a wrong CRC.
    """

    def __init__(self, max_body_bytes: int = MAX_BODY_BYTES) -> None:
        self.max_body_bytes = int(max_body_bytes)
        self._buffer = bytearray()
        self._header: Header | None = None
        self.crc_failures = 0

    def feed(self, data: bytes) -> list[tuple[Header, bytes]]:
        self._buffer += data
        out = []
        while True:
            if self._header is None:
                if len(self._buffer) < HEADER_SIZE:
                    return out
                header = unpack_header(bytes(self._buffer[:HEADER_SIZE]))
                if header.body_size > self.max_body_bytes:
                    raise IgtlFormatError(f"OpenIGTLink {header.type_name} body of {header.body_size} "
                                          f"bytes (at most {self.max_body_bytes} here)")
                self._header = header
                del self._buffer[:HEADER_SIZE]
            size = self._header.body_size
            if len(self._buffer) < size:
                return out
            body = bytes(self._buffer[:size])
            del self._buffer[:size]
            header, self._header = self._header, None
            if crc64(body) != header.crc:
                self.crc_failures += 1
                continue
            out.append((header, body))


# bodies
def image_body(values: np.ndarray, spacing_mm: float, *, centre_mm=(0.0, 0.0, 0.0)) -> bytes:
    """IMAGE content of a (rows, cols) float32 grid: i runs along a row (the columns), j down the
    rows, one slice; ``spacing_mm`` both ways and as the slice's thickness; axes along R, A, S of
    RAS; the grid's centre at ``centre_mm``. Scalar float32, big-endian."""
    grid = np.asarray(values, dtype=">f4")
    if grid.ndim != 2 or not (0 < grid.shape[0] <= 65535 and 0 < grid.shape[1] <= 65535):
        raise ValueError(f"an IMAGE grid must be 2-D of 1..65535 a side, got shape {grid.shape}")
    spacing = float(spacing_mm)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"IMAGE spacing must be positive, got {spacing_mm!r} mm")
    rows, cols = grid.shape
    matrix = (spacing, 0.0, 0.0, 0.0, spacing, 0.0, 0.0, 0.0, spacing, *map(float, centre_mm))
    head = _IMAGE_HEADER.pack(1, 1, IMAGE_SCALAR_FLOAT32, IMAGE_ENDIAN_BIG, IMAGE_COORD_RAS,
                              cols, rows, 1, *matrix, 0, 0, 0, cols, rows, 1)
    return head + np.ascontiguousarray(grid).tobytes()


# SENSOR's 64-bit UNIT (unit.md): a 4-bit prefix, then six (6-bit unit, 4-bit exponent) pairs
UNIT_METER, UNIT_SECOND = 0x01, 0x03
UNIT_NEWTON, UNIT_PASCAL = 0x0B, 0x0C
PREFIX_NONE, PREFIX_KILO = 0x0, 0x3


def sensor_unit(*units: tuple[int, int], prefix: int = PREFIX_NONE) -> int:
    """The UNIT field of a product of up to six SI units, each (unit, exponent -6..7), with a prefix:
    ``sensor_unit((UNIT_NEWTON, 1))`` is N, ``sensor_unit((UNIT_METER, 1), (UNIT_SECOND, -2))`` m/s^2."""
    if not (0 < len(units) <= 6 and 0 <= prefix < 16):
        raise ValueError(f"a SENSOR unit is 1..6 SI units with a prefix 0..15, got {units}, {prefix}")
    field = prefix << 60
    for i, (unit, exponent) in enumerate(units):
        if not (0 < unit < 64 and -6 <= exponent <= 7):
            raise ValueError(f"no SENSOR unit {unit} ^ {exponent}")
        field |= ((unit << 4) | (exponent & 0xF)) << (50 - 10 * i)
    return field


def sensor_body(values, unit: int, status: int = 0) -> bytes:
    """SENSOR content: up to 255 float64 readings in one ``unit`` (``sensor_unit``)."""
    data = np.asarray(values, dtype=">f8").reshape(-1)
    if len(data) > 255:
        raise ValueError(f"a SENSOR message carries at most 255 values, got {len(data)}")
    return struct.pack(">BBQ", len(data), status, unit) + data.tobytes()


def string_body(text: str) -> bytes:
    """STRING content in UTF-8 (MIBenum 106; ASCII text is the same bytes), at most 65535 bytes."""
    raw = text.encode("utf-8")
    if len(raw) > MAX_STRING_BYTES:
        raise ValueError(f"a STRING message carries at most {MAX_STRING_BYTES} bytes, got {len(raw)}")
    encoding = STRING_ENCODING_ASCII if raw.isascii() else STRING_ENCODING_UTF8
    return struct.pack(">HH", encoding, len(raw)) + raw


_TRANSFORM = struct.Struct(">12f")
TRANSFORM_BODY_SIZE = _TRANSFORM.size  # 48


def transform_body(matrix) -> bytes:
    """TRANSFORM content of a 4x4 homogeneous matrix (mm): the upper 3x4, column by column
    (R11 R21 R31 R12 ... R33, then TX TY TZ), float32."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValueError(f"a TRANSFORM is a finite 4x4 matrix, got shape {m.shape}")
    return _TRANSFORM.pack(*m[:3, :3].T.reshape(-1), *m[:3, 3])


def read_transform(body: bytes) -> np.ndarray:
    """The 4x4 matrix (mm) of a TRANSFORM body; ``IgtlFormatError`` for a body of the wrong size or
    a value that is not finite."""
    if len(body) != TRANSFORM_BODY_SIZE:
        raise IgtlFormatError(f"TRANSFORM body of {len(body)} bytes (expected {TRANSFORM_BODY_SIZE})")
    v = np.array(_TRANSFORM.unpack(body), dtype=np.float64)
    if not np.isfinite(v).all():
        raise IgtlFormatError("TRANSFORM with a value that is not finite")
    m = np.eye(4)
    m[:3, :3] = v[:9].reshape(3, 3).T
    m[:3, 3] = v[9:]
    return m
