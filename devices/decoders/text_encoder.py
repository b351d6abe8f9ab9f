"""What a text board prints (``format = "text"``): the emulator's and the tests' source of lines, and the line
checksums the decoder checks."""

from __future__ import annotations

import numpy as np

from devices.decoders.base import BoardEncoder
from devices.decoders.checksums import checksum
from devices.decoders.cycles import TextCycle

TICK_US = {"time_us": 1.0, "time_ms": 1000.0, "time_s": 1e6}


def line_checksum(payload: bytes, kind: str) -> int:
    """A line's checksum (``xor8``, ``sum8`` or ``crc16`` of the bytes between the prefix and the ``*``)."""
    return checksum(kind, payload)


def checksum_digits(kind: str) -> int:
    """Hex digits of a line checksum after its ``*``."""
    return 4 if kind == "crc16" else 2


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

    def cells(self, counts: np.ndarray) -> np.ndarray:
        """Each frame's values as the board prints them: ``(n, values)`` strings."""
        values = self.wire.layout.values_of(counts)
        if self.wire.integers:
            return np.rint(values).astype(np.int64).astype(str)
        return np.char.mod("%.9g", values)

    def checksum_text(self, value: int) -> bytes:
        """``*HH`` (or ``*HHHH``) of a line checksum."""
        return b"*%0*X" % (checksum_digits(self.wire.checksum), value)

    def line(self, payload: bytes) -> bytes:
        """A data line: the prefix, ``payload`` (the values), its checksum, the line end."""
        w = self.wire
        check = b"" if w.checksum == "none" else self.checksum_text(line_checksum(payload, w.checksum))
        return w.prefix + payload + check + w.terminator

    def frames(self, counts: np.ndarray, first_seq: int, device_time_us: np.ndarray) -> list[bytes]:
        """Each frame's bytes (its marker, lines and blank line), one item per frame."""
        w = self.wire
        cells = self.cells(counts)
        sep = b"\t" if w.delimiter is None else w.delimiter.encode()
        per = w.values_per_line
        out = []
        for i in range(cells.shape[0]):
            lead = [self.lead(kind, first_seq + i, int(device_time_us[i])) for kind in w.leading]
            if not w.terminator:
                out.append(sep.join(x.encode() for x in (*lead, *cells[i])) + sep)
                continue
            lines = []
            if w.marker:
                lines.append(w.marker + b" " + str(first_seq + i).encode() + w.terminator)
            for j in range(w.lines_per_frame):
                row = cells[i, j * per:(j + 1) * per]
                lines.append(self.line(sep.join(x.encode() for x in ((*lead, *row) if j == 0 else row))))
            if w.blank_between:
                lines.append(w.terminator)
            out.append(b"".join(lines))
        return out

    def cycle(self, counts: np.ndarray) -> TextCycle:
        """The frames of a table of counts, encoded once (``devices.decoders.cycles``)."""
        return TextCycle(self, counts)

    @staticmethod
    def lead(kind: str, seq: int, time_us: int) -> str:
        """A leading value: the sequence number, the time in the wire's unit, or 0 (``skip``)."""
        if kind == "seq":
            return str(seq)
        if kind in TICK_US:
            value = time_us / TICK_US[kind]
            return f"{value:.6f}" if kind == "time_s" else str(int(value))
        return "0"
