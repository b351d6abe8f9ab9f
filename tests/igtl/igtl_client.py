"""An OpenIGTLink client written apart from devices/igtl: its own header parser, CRC and IMAGE reader.

Written from the protocol's documents alone (header.md, image.md, sensordata.md,
string.md), sharing no code with Palpate's encoder, so that a mistake there (a
byte order, a field out of place, a wrong CRC) shows here as a message that does
not parse or a value that does not match.
"""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

ECMA_182 = 0x42F0E1EBA9EA3693


def crc64_bitwise(data: bytes) -> int:
    """CRC-64/ECMA-182 one bit at a time (MSB first, init 0, no reflection, no final xor)."""
    crc = 0
    for byte in data:
        crc ^= byte << 56
        for _ in range(8):
            top = crc >> 63
            crc = (crc << 1) & 0xFFFFFFFFFFFFFFFF
            if top:
                crc ^= ECMA_182
    return crc


@dataclass
class Message:
    type_name: str
    device_name: str
    timestamp_s: float
    body: bytes


def parse_stream(data: bytes) -> tuple[list[Message], bytes]:
    """Whole messages at the start of ``data`` and what is left; a CRC that fails is an AssertionError."""
    out = []
    i = 0
    while len(data) - i >= 58:
        version = int.from_bytes(data[i:i + 2], "big")
        assert version == 1, f"header version {version}"
        type_name = data[i + 2:i + 14].rstrip(b"\0").decode("ascii")
        device = data[i + 14:i + 34].rstrip(b"\0").decode("ascii")
        stamp = int.from_bytes(data[i + 34:i + 42], "big")
        size = int.from_bytes(data[i + 42:i + 50], "big")
        crc = int.from_bytes(data[i + 50:i + 58], "big")
        if len(data) - i - 58 < size:
            break
        body = data[i + 58:i + 58 + size]
        assert crc64_bitwise(body) == crc, f"{type_name} {device}: CRC does not match its body"
        out.append(Message(type_name, device, (stamp >> 32) + (stamp & 0xFFFFFFFF) / 2 ** 32, body))
        i += 58 + size
    return out, data[i:]


@dataclass
class Image:
    size_ijk: tuple[int, int, int]
    scalar_type: int
    endian: int
    coordinate: int
    columns_ijk: np.ndarray  # (3, 3): the i, j, k direction vectors scaled by their spacing
    centre_mm: np.ndarray
    subvolume_offset: tuple[int, int, int]
    subvolume_size: tuple[int, int, int]
    values: np.ndarray  # (k, j, i)


def read_image(body: bytes) -> Image:
    version, components, scalar, endian, coord = struct.unpack(">HBBBB", body[:6])
    assert (version, components) == (1, 1)
    ri, rj, rk = struct.unpack(">3H", body[6:12])
    matrix = np.array(struct.unpack(">12f", body[12:60]))
    offset = struct.unpack(">3H", body[60:66])
    sub = struct.unpack(">3H", body[66:72])
    dtype = {10: "f4", 11: "f8"}[scalar]
    order = {1: ">", 2: "<"}[endian]
    values = np.frombuffer(body[72:], dtype=order + dtype)
    assert values.size == sub[0] * sub[1] * sub[2], "image data is not the subvolume's size"
    return Image((ri, rj, rk), scalar, endian, coord, matrix[:9].reshape(3, 3), matrix[9:],
                 offset, sub, values.reshape(sub[2], sub[1], sub[0]))


def read_sensor(body: bytes) -> tuple[int, np.ndarray]:
    n, _status, unit = struct.unpack(">BBQ", body[:10])
    return unit, np.frombuffer(body[10:10 + 8 * n], dtype=">f8")


def read_string(body: bytes) -> str:
    encoding, length = struct.unpack(">HH", body[:4])
    assert encoding in (3, 106)
    return body[4:4 + length].decode("utf-8")


def receive_all(port: int, timeout_s: float = 60.0, host: str = "127.0.0.1") -> list[Message]:
    """Every message until the server closes the connection."""
    deadline = time.monotonic() + timeout_s
    with socket.create_connection((host, port), timeout=5.0) as sock:
        data = b""
        while time.monotonic() < deadline:
            chunk = sock.recv(1 << 16)
            if not chunk:
                break
            data += chunk
    messages, rest = parse_stream(data)
    assert rest == b"", f"{len(rest)} bytes of a half message at the end"
    return messages
