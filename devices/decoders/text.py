"""``format = "text"``: a board that prints its frames as lines of numbers (docs/protocol.md, "Boards").

A frame is ``lines_per_frame`` lines (or, with ``line_ending = "none"``, every
``rows * cols * films`` values of an unbroken stream, a frame beginning after a
pause of ``frame_gap_s``), each of
``values_per_line`` numbers split by ``delimiter`` (whitespace by default; a
trailing delimiter is allowed). Options: a ``prefix`` every data line starts
with (other lines are skipped and counted), a ``frame_marker`` line or a blank
line between frames (a lost line then costs one frame, not every frame after
it), ``header_lines`` lines at the start of a connection that are not data
(a banner, a CSV header row), ``leading`` values before a frame's first value
(``seq``, ``time_us``/``time_ms``/``time_s``, ``skip``), and a line checksum
(``*HH`` after the values, ``xor8`` or ``sum8`` of the bytes between the prefix
and the ``*``, as NMEA does; or ``*HHHH``, ``crc16``: CRC-16/CCITT-FALSE, which
also finds two flipped bits that an XOR misses). Values are ``integer`` or ``float`` numbers; a
line that is anything else, or has the wrong number of values, is rejected with
its line number and why.
"""

from __future__ import annotations

import time

import numpy as np

from devices.decoders.base import COMMON_FIELDS, LAYOUT_FIELDS, BoardWire, FrameDecoder
from devices.decoders.text_encoder import TICK_US, TextEncoder, checksum_digits, line_checksum
from devices.toml_schema import Boolean, Integer, Number, Section, Table, Text, TextList
from devices.types import DeviceInfo

NAME = "text"
LINE_ENDINGS = {"lf": b"\n", "crlf": b"\r\n", "cr": b"\r", "none": b""}
DELIMITER_NAMES = {"whitespace": None, "tab": "\t", "comma": ",", "semicolon": ";", "space": " "}
LEADING = ("seq", "time_us", "time_ms", "time_s", "skip")
JOIN_QUIET_S = 0.05  # a link silent this long (plus two frames) after the open: the first line is whole
MAX_TOKEN_BYTES = 40  # "-1.2345678901234567e+308" and some room: a longer token is no number

TABLE = Table({
    "format": Text(choices=(NAME,)),
    **COMMON_FIELDS, **LAYOUT_FIELDS,
    "line_ending": Text(choices=tuple(LINE_ENDINGS), default="lf"),
    "delimiter": Text(default="whitespace", nonempty=True),
    "lines_per_frame": Integer(1, 4096, default=1),
    "values_per_line": Integer(1, 16384, default=None),
    "prefix": Text(default=""),
    "frame_marker": Text(default=""),
    "blank_line_between_frames": Boolean(default=False),
    "header_lines": Integer(0, 1000, default=0),
    "number": Text(choices=("integer", "float"), default="integer"),
    "leading": TextList(LEADING, max_len=8, default=()),
    "checksum": Text(choices=("none", "xor8", "sum8", "crc16"), default="none"),
    "frame_gap_s": Number(0.0, 10.0, lo_open=True, unit="s", default=None),
}, closed=True, name="[wire] of a text board")


class TextWire(BoardWire):
    """A checked ``[wire]`` section of ``format = "text"`` for one device."""

    name = NAME

    def __init__(self, section: Section, info: DeviceInfo) -> None:
        super().__init__(section, info)
        self.terminator = LINE_ENDINGS[section["line_ending"]]
        d = section["delimiter"]
        if d in DELIMITER_NAMES:
            self.delimiter = DELIMITER_NAMES[d]
        elif len(d) != 1 or d in "0123456789.+-eE*" or not d.isprintable():
            section.out_of_range("delimiter", "must be one printable character that is no part of a "
                                 "number (e.g. \",\", \";\", \"|\") or whitespace, tab, comma, semicolon, space", d)
        else:
            self.delimiter = d
        self.lines_per_frame = section["lines_per_frame"]
        total = self.layout.values
        per_line = section["values_per_line"]
        if per_line is None:
            if total % self.lines_per_frame:
                section.out_of_range("lines_per_frame", f"does not divide the frame's {total} values "
                                     f"([device] rows x cols x films = {info.rows} x {info.cols} x {info.films})",
                                     self.lines_per_frame)
            per_line = total // self.lines_per_frame
        elif per_line * self.lines_per_frame != total:
            section.out_of_range("values_per_line", f"is {per_line} on each of {self.lines_per_frame} lines, "
                                 f"but [device] rows x cols x films = {info.rows} x {info.cols} x {info.films} "
                                 f"= {total} values", per_line)
        self.values_per_line = per_line
        self.prefix = section["prefix"].encode()
        self.marker = section["frame_marker"].encode()
        self.blank_between = section["blank_line_between_frames"]
        if not self.terminator and (self.lines_per_frame > 1 or self.marker or self.blank_between or self.prefix
                                    or section["checksum"] != "none"):
            section.out_of_range("line_ending", "is none: frames are counted in values, so lines_per_frame, "
                                 "prefix, frame_marker, blank_line_between_frames and checksum do not apply",
                                 "none")
        if section["frame_gap_s"] is not None and self.terminator:
            section.out_of_range("frame_gap_s", "applies to line_ending = \"none\" only (lines mark frames)",
                                 section["frame_gap_s"])
        # a pause this long begins a frame: half a period, and longer than the serial reader's nap (8 ms)
        self.frame_gap_s = section["frame_gap_s"] or max(0.5 / info.sample_rate_hz, 0.010)
        self.header_lines = section["header_lines"]
        self.integers = section["number"] == "integer"
        self.leading = section["leading"]
        for kind in ("seq",):
            if self.leading.count(kind) > 1:
                section.out_of_range("leading", f"names {kind} more than once", list(self.leading))
        if sum(k in TICK_US for k in self.leading) > 1:
            section.out_of_range("leading", "names more than one time", list(self.leading))
        self.checksum = section["checksum"]
        line_values = per_line + len(self.leading)
        self.max_line_bytes = len(self.prefix) + line_values * (MAX_TOKEN_BYTES + 2) + 8

    def decoder(self, info: DeviceInfo) -> TextDecoder:
        return TextDecoder(self, info)

    def encoder(self, info: DeviceInfo) -> TextEncoder:
        return TextEncoder(self, info)


class TextDecoder(FrameDecoder):
    """Lines (or an unbroken stream of values) to frames; every line that is not data is counted."""

    def __init__(self, wire: TextWire, info: DeviceInfo) -> None:
        seq_bits = 32 if "seq" in wire.leading else None
        # a time in seconds is taken in microseconds; a board's counter of us or ms wraps at 2**32
        tick = next(((1000.0 if k == "time_ms" else 1.0) for k in wire.leading if k in TICK_US), None)
        super().__init__(info, wire.layout, seq_bits=seq_bits, tick_us=tick, tick_modulus=1 << 32)
        self.wire = wire
        self.layout_rate_hz = info.sample_rate_hz
        self._tail = b""  # bytes held back for the next read (an unfinished line)
        self._fed = 0  # bytes fed so far
        self._pending = bytearray()  # line_ending none: an unfinished value
        self._overlong = False
        self._synced = False  # the first line end (or value separator) since the connection opened was seen
        self.skipped_start_bytes = 0  # before it: the end of a line the board was sending when we joined
        self._opened_s = time.monotonic()  # on the clock of feed's host_time_s (the serial source's)
        self.lines = 0  # whole lines received since the connection opened
        self.skipped_start_lines = 0  # data lines of the frame we joined in the middle of
        self._opened = not (wire.marker or wire.blank_between)  # a frame began (at a marker, a blank line)
        self.header_skipped = 0
        self.other_lines = 0  # lines without the prefix, skipped
        self.first_other = ""
        self._frame_lines: list[np.ndarray] = []  # the values of the frame being assembled
        self._frame_start = 0  # its first line's number
        self._frame_text = ""
        self._lead: tuple[int | None, int | None] = (None, None)
        self._tokens: list[bytes] = []  # line_ending none: the values of the frame being assembled
        self._last_feed_s: float | None = None  # ... and when the last read came (a pause begins a frame)
        self._bytes = 0

    # ------------------------------------------------------------- lines

    def _parse(self, data: bytes, host_time_s: float) -> None:
        term = self.wire.terminator
        if not self._synced and host_time_s - self._opened_s >= JOIN_QUIET_S + 2 / self.layout_rate_hz:
            self._synced = True  # the link was quiet when we joined: the board starts a line now
        if not term:
            self._parse_stream(data, host_time_s)
            return
        # what was held back comes first: an unfinished line, or (while skipping) the bytes that may
        # begin a line end split across two reads
        base = self._fed - len(self._tail)  # stream offset of data[0]
        self._fed += len(data)
        data = self._tail + data
        self._tail = b""
        start = 0
        while (end := data.find(term, start)) >= 0:
            piece = data[start:end]
            start = end + len(term)
            if not self._synced:  # joined mid-line: what came before the first line end is no whole line
                self._synced = True
                self.skipped_start_bytes = base + start
            elif self._overlong:
                self._overlong = False
                self.lines += 1
                self._abandon_frame()
                self.rejects.add(f"line {self.lines}", f"longer than {self.wire.max_line_bytes} bytes "
                                 "(no line end where one was due)")
            else:
                self._line(piece)
        rest = data[start:]
        if self._synced and not self._overlong and len(rest) > self.wire.max_line_bytes:
            self._overlong = True  # it cannot be a line: counted once its end comes, never held
        if not self._synced or self._overlong:
            self._tail = rest[len(rest) - len(term) + 1:]
        else:
            self._tail = rest

    def _line(self, raw: bytes) -> None:
        self.lines += 1
        w = self.wire
        if w.terminator == b"\n" and raw.endswith(b"\r"):
            raw = raw[:-1]
        elif w.terminator == b"\r" and raw.startswith(b"\n"):
            raw = raw[1:]
        if len(raw) > w.max_line_bytes:
            self._abandon_frame()
            self.rejects.add(f"line {self.lines}", f"longer than {w.max_line_bytes} bytes", raw)
            return
        if not raw.strip():
            if w.blank_between:
                self._abandon_frame()
                self._opened = True
            return
        if w.marker and raw.startswith(w.marker):
            self._abandon_frame()
            self._frame_start = self.lines + 1
            self._opened = True
            return
        if w.prefix:
            if not raw.startswith(w.prefix):
                self.other_lines += 1
                if not self.first_other:
                    self.first_other = raw[:60].decode("ascii", "backslashreplace")
                return
            raw = raw[len(w.prefix):]
        if w.checksum != "none":
            raw = self._checked(raw)
            if raw is None:
                return
        first = not self._frame_lines
        lead = len(w.leading) if first else 0
        tokens = raw.split(None if w.delimiter is None else w.delimiter.encode())
        if tokens and not tokens[-1].strip():  # a trailing delimiter
            tokens.pop()
        want = w.values_per_line + lead
        if len(tokens) != want:
            if self._header(raw):
                return
            self._abandon_frame()
            extra = f" (with {lead} leading: {', '.join(w.leading)})" if lead else ""
            self.rejects.add(f"line {self.lines}", f"{len(tokens)} values, expected {want}{extra}", raw)
            return
        try:
            values = self._numbers(tokens)
        except (ValueError, OverflowError):
            if self._header(raw):
                return
            self._abandon_frame()
            bad = next((t for t in tokens if not _is_number(t, w.integers)), b"?")
            kind = "an integer" if w.integers else "a number"
            self.rejects.add(f"line {self.lines}", f"{bad[:20].decode('ascii', 'backslashreplace')!r} "
                             f"is not {kind}", raw)
            return
        if not self._opened:  # frames begin at a marker (or after a blank line), and none did
            if self.packets == 0:  # the rest of a frame we joined in the middle of
                self.skipped_start_lines += 1
            else:
                what = "frame marker" if w.marker else "blank line"
                self.rejects.add(f"line {self.lines}", f"data with no {what} before it", raw)
            return
        if first:
            self._frame_start = self.lines
            self._frame_text = raw
            self._lead = self._leading(values[:lead])
        self._frame_lines.append(values[lead:])
        if len(self._frame_lines) == w.lines_per_frame:
            self._opened = not (w.marker or w.blank_between)
            where = (f"line {self._frame_start}" if w.lines_per_frame == 1
                     else f"frame of lines {self._frame_start}-{self.lines}")
            values = np.concatenate(self._frame_lines) if len(self._frame_lines) > 1 else self._frame_lines[0]
            self._frame_lines = []
            seq, ticks = self._lead
            self._frame(values, where, self._frame_text, seq=seq, ticks=ticks)

    def _header(self, raw: bytes) -> bool:
        """A line that is not data among the first ``header_lines`` of the connection: skipped, not rejected."""
        if self.header_skipped < self.wire.header_lines and self.lines <= self.wire.header_lines:
            self.header_skipped += 1
            return True
        return False

    def _checked(self, raw: bytes) -> bytes | None:
        star = raw.rfind(b"*")
        digits = checksum_digits(self.wire.checksum)
        if star < 0 or len(raw) - star != digits + 1:
            self._abandon_frame()
            self.rejects.add(f"line {self.lines}", f"no *{'H' * digits} checksum at its end", raw)
            return None
        try:
            given = int(raw[star + 1:], 16)
        except ValueError:
            given = -1
        payload = raw[:star]
        if given != line_checksum(payload, self.wire.checksum):
            self._abandon_frame()
            self.rejects.add(f"line {self.lines}", f"{self.wire.checksum} checksum mismatch", raw)
            return None
        return payload

    def _numbers(self, tokens: list[bytes]) -> np.ndarray:
        arr = np.array(tokens, dtype=bytes)
        if self.wire.integers:
            return arr.astype(np.int64).astype(np.float64)
        return arr.astype(np.float64)

    def _leading(self, lead: np.ndarray) -> tuple[int | None, int | None]:
        """The frame's own sequence number and clock ticks, from its leading values."""
        seq = ticks = None
        for kind, value in zip(self.wire.leading, lead.tolist(), strict=True):
            if kind == "seq":
                seq = int(value)
            elif kind in TICK_US:
                ticks = int(round(value * 1e6)) if kind == "time_s" else int(value)
        return seq, ticks

    def _abandon_frame(self) -> None:
        """A frame cut short (a bad line, a marker, a blank line before its last line): rejected."""
        if self._frame_lines:
            got = len(self._frame_lines)
            self._frame_lines = []
            self.rejects.add(f"frame from line {self._frame_start}",
                             f"{got} of {self.wire.lines_per_frame} lines", self._frame_text)

    # ------------------------------------------------------------- line_ending = "none"

    def _parse_stream(self, data: bytes, host_time_s: float) -> None:
        """Values with no line ends: every frame's worth of values is a frame.

        Where a frame begins is known only from a pause: the first value of a read
        that comes ``frame_gap_s`` or more after the previous one (the link was
        quiet) begins a frame; a frame in progress then is cut short (rejected).
        Until the first such pause after the connection opened (unless the link was
        quiet at the open) nothing is read: a board that sends its frames back to
        back cannot be joined.
        """
        w = self.wire
        sep = None if w.delimiter is None else w.delimiter.encode()
        quiet = self._last_feed_s is not None and host_time_s - self._last_feed_s >= w.frame_gap_s
        self._last_feed_s = host_time_s
        if quiet:
            self._synced = True
            if self._tokens or self._pending:
                self._stream_reject(bytes(self._pending), f"a pause of {w.frame_gap_s * 1000:.0f} ms or more began a "
                                    "new frame")
                self._pending.clear()
        if not self._synced:
            self.skipped_start_bytes += len(data)
            return
        text = bytes(self._pending) + data
        self._pending.clear()
        parts = text.split(sep) if sep is not None else text.split()
        # the last piece may continue in the next chunk (unless the data ended on a separator)
        ends_clean = text[-1:].isspace() if sep is None else text.endswith(sep)
        if parts and not ends_clean:
            tail = parts.pop()
            if len(tail) <= MAX_TOKEN_BYTES:
                self._pending += tail
            else:
                self._bytes += len(tail)
                self._stream_reject(tail, "longer than a number")
        want = w.layout.values + len(w.leading)
        for token in parts:
            self._bytes += len(token) + 1
            if not token.strip():
                continue
            if len(token) > MAX_TOKEN_BYTES or not _is_number(token, w.integers):
                self._stream_reject(token, "is not an integer" if w.integers else "is not a number")
                continue
            self._tokens.append(token)
            if len(self._tokens) == want:
                values = self._numbers(self._tokens)  # each token checked: no error here
                lead = len(w.leading)
                seq, ticks = self._leading(values[:lead])
                self._tokens = []
                self._frame(values[lead:], f"frame ending at byte {self._bytes}", seq=seq, ticks=ticks)

    def _stream_reject(self, token: bytes, why: str) -> None:
        shown = f"{token[:20].decode('ascii', 'backslashreplace')!r} " if token else ""
        self.rejects.add(f"value at byte {self._bytes}", f"{shown}{why}"
                         + (f"; the frame in progress ({len(self._tokens)} values) is lost" if self._tokens else ""))
        self._tokens = []

    def report(self) -> dict:
        return {"lines": self.lines, "skipped_start_bytes": self.skipped_start_bytes,
                "skipped_start_lines": self.skipped_start_lines,
                "header_lines_skipped": self.header_skipped,
                "lines_without_prefix": self.other_lines, "first_line_without_prefix": self.first_other}


def _first_separator(data: bytes, sep: bytes, whitespace: bool) -> int:
    if not whitespace:
        return data.find(sep)
    return next((i for i, b in enumerate(data) if b in b" \t\r\n"), -1)


def _is_number(token: bytes, integers: bool) -> bool:
    try:
        value = (int if integers else float)(token)
    except ValueError:
        return False
    return not integers or -(1 << 63) <= value < (1 << 63)


WIRE = TextWire
