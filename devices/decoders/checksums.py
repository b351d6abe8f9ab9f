"""The checksums boards send, and each one over a changing head and a fixed tail without reading the tail again.

``checksum(kind, data)``: ``sum8``, ``xor8``, ``crc16`` (CRC-16/CCITT-FALSE:
poly 0x1021, init 0xFFFF), ``crc16-modbus`` (reflected 0xA001, init 0xFFFF),
``crc32`` (zlib's). ``TailChecksum(kind)`` is what the emulator's precomputed
frames need: the same value for ``head + tail`` when the tail is one of a cycle's
fixed frames and only the head (a sequence number, a time) changes. A CRC is
linear over GF(2): the register after the tail is the register after the head
shifted by the tail's length (a linear map, applied by byte tables) xor the
tail's own register from zero, computed once per tail.
"""

from __future__ import annotations

import binascii
import zlib
from functools import lru_cache

import numpy as np

KINDS = ("sum8", "xor8", "crc16", "crc16-modbus", "crc32")


def _modbus_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_MODBUS = _modbus_table()
_MODBUS_NP = np.array(_MODBUS, np.uint16)
_M32 = 0xFFFFFFFF


def _modbus_raw(data: bytes, state: int) -> int:
    for b in data:
        state = (state >> 8) ^ _MODBUS[(state ^ b) & 0xFF]
    return state


# A CRC as a register: raw(data, state) -> state after data; init and xorout make the value.
_CRCS = {
    "crc16": (lambda d, s: binascii.crc_hqx(d, s), 0xFFFF, 0, 16),
    "crc16-modbus": (_modbus_raw, 0xFFFF, 0, 16),
    "crc32": (lambda d, s: zlib.crc32(d, s ^ _M32) ^ _M32, _M32, _M32, 32),
}


def checksum(kind: str, data: bytes) -> int:
    """The checksum ``kind`` of ``data`` (one of ``KINDS``)."""
    if kind == "sum8":
        return sum(data) & 0xFF
    if kind == "xor8":
        return int(np.bitwise_xor.reduce(np.frombuffer(data, np.uint8))) if data else 0
    raw, init, xorout, _width = _CRCS[kind]
    return raw(data, init) ^ xorout


@lru_cache(maxsize=4096)
def _shift_tables(kind: str, length: int) -> tuple[tuple[int, ...], ...]:
    """Byte tables of the linear map 'the register carried over ``length`` zero bytes'."""
    raw, _init, _xorout, width = _CRCS[kind]
    zeros = bytes(length)
    basis = [raw(zeros, 1 << i) for i in range(width)]  # raw is linear in its state over zeros
    tables = []
    for j in range(width // 8):
        table = [0] * 256
        for v in range(1, 256):
            low = v & -v  # the lowest set bit: table[v] = table[v - low] ^ image(low)
            table[v] = table[v ^ low] ^ basis[8 * j + low.bit_length() - 1]
        tables.append(tuple(table))
    return tuple(tables)


class TailChecksum:
    """Checksums of ``head + tails[i]`` for fixed tails and any head, reading each tail once.

    ``add(tail) -> i`` keeps what tail ``i`` contributes; ``value(head, i)`` equals
    ``checksum(kind, head + tail)``.
    """

    def __init__(self, kind: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"checksum kind {kind!r} is not one of {', '.join(KINDS)}")
        self.kind = kind
        self._tails: list[tuple[int, tuple]] = []

    def add(self, tail: bytes) -> int:
        kind = self.kind
        if kind == "sum8":
            token = (sum(tail) & 0xFF, ())
        elif kind == "xor8":
            token = (checksum("xor8", tail), ())
        else:
            raw = _CRCS[kind][0]
            token = (raw(tail, 0), _shift_tables(kind, len(tail)))
        self._tails.append(token)
        return len(self._tails) - 1

    def add_many(self, tails: np.ndarray) -> None:
        """Every row of a ``(n, length)`` uint8 array as a tail (sums, XORs and the modbus CRC of all at once)."""
        kind = self.kind
        if kind in ("sum8", "xor8"):
            values = (tails.sum(axis=1, dtype=np.int64) & 0xFF if kind == "sum8"
                      else np.bitwise_xor.reduce(tails, axis=1) if tails.shape[1] else np.zeros(len(tails), int))
            self._tails.extend((int(v), ()) for v in values)
            return
        if kind != "crc16-modbus" or tails.shape[0] < 8:
            for row in tails:
                self.add(row.tobytes())
            return
        state = np.full(tails.shape[0], 0, np.uint16)
        for col in tails.T:  # byte by byte over every tail together
            state = (state >> 8) ^ _MODBUS_NP[(state ^ col) & 0xFF]
        shift = _shift_tables(kind, tails.shape[1])
        self._tails.extend((int(s), shift) for s in state)

    def value(self, head: bytes, i: int) -> int:
        tail, shift = self._tails[i]
        kind = self.kind
        if kind == "sum8":
            return (sum(head) + tail) & 0xFF
        if kind == "xor8":
            return checksum("xor8", head) ^ tail
        raw, init, xorout, _width = _CRCS[kind]
        s = raw(head, init)
        carried = 0
        for table in shift:
            carried ^= table[s & 0xFF]
            s >>= 8
        return carried ^ tail ^ xorout
