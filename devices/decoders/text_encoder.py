"""What a text board prints (``format = "text"``): the emulator's and the tests' source of lines, and the line
checksums the decoder checks."""

from __future__ import annotations

import binascii

import numpy as np

from devices.decoders.base import BoardEncoder

TICK_US = {"time_us": 1.0, "time_ms": 1000.0, "time_s": 1e6}


def line_checksum(payload: bytes, kind: str) -> int:
    if kind == "crc16":
        return binascii.crc_hqx(payload, 0xFFFF)
    return (sum(payload) if kind == "sum8" else _xor(payload)) & 0xFF


def checksum_digits(kind: str) -> int:
    """Hex digits of a line checksum after its ``*``."""
    return 4 if kind == "crc16" else 2


def _xor(data: bytes) -> int:
    out = 0
    for b in data:
        out ^= b
    return out


class TextEncoder(BoardEncoder):
    """What a text board with this ``[wire]`` prints: the emulator's and the tests' source of lines."""

    def start(self) -> bytes:
        """What the board prints when it starts: a line end (a receiver that joined mid-line starts with the
        next), then a banner of ``header_lines`` lines."""
        w = self.wire
        if not w.terminator:
            return b"\t" if w.delimiter is None else w.delimiter.encode()
        lines = [b"# palpate emulator: a text board"] + [b"# " + b"r" * (i + 1) for i in range(w.header_lines - 1)]
        return w.terminator + b"".join(line + w.terminator for line in lines[:w.header_lines])

    def frames(self, counts: np.ndarray, first_seq: int, device_time_us: np.ndarray) -> list[bytes]:
        """Each frame's bytes (its marker, lines and blank line), one item per frame."""
        w = self.wire
        values = w.layout.values_of(counts)
        sep = b"\t" if w.delimiter is None else w.delimiter.encode()
        if w.integers:
            cells = np.rint(values).astype(np.int64).astype(str)
        else:
            cells = np.char.mod("%.9g", values)
        per = w.values_per_line
        out = []
        for i in range(values.shape[0]):
            lead = [self._lead(kind, first_seq + i, int(device_time_us[i])) for kind in w.leading]
            if not w.terminator:
                out.append(sep.join(x.encode() for x in (*lead, *cells[i])) + sep)
                continue
            lines = []
            if w.marker:
                lines.append(w.marker + b" " + str(first_seq + i).encode() + w.terminator)
            for j in range(w.lines_per_frame):
                row = cells[i, j * per:(j + 1) * per]
                payload = sep.join(x.encode() for x in ((*lead, *row) if j == 0 else row))
                if w.checksum != "none":
                    payload += b"*%0*X" % (checksum_digits(w.checksum), line_checksum(payload, w.checksum))
                lines.append(w.prefix + payload + w.terminator)
            if w.blank_between:
                lines.append(w.terminator)
            out.append(b"".join(lines))
        return out

    @staticmethod
    def _lead(kind: str, seq: int, time_us: int) -> str:
        if kind == "seq":
            return str(seq)
        if kind in TICK_US:
            value = time_us / TICK_US[kind]
            return f"{value:.6f}" if kind == "time_s" else str(int(value))
        return "0"
