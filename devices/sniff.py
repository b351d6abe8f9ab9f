"""Guess how an unknown board sends its frames, from a few seconds of its bytes: a ``[wire]`` section to paste.

``propose(data, arrivals)`` looks at the bytes a port sent (and when each read
arrived) and returns a ``Proposal``: the ``[wire]`` keys it found, what it saw
(comments for a person) and how many values a frame holds, which the device
file's ``[device]`` must match (rows x cols x films). It recognises:

- protocol v1 (COBS packets with Palpate's magic and a valid CRC): no section needed;
- text: the line ending, a prefix common to the data lines, a ``*HH`` checksum,
  the delimiter that splits every line into the same number of numbers,
  integers or floats, a leading counter or clock column, a frame marker line
  or a blank line between frames (with the lines between them), header lines
  at the start, and the line rate;
- binary: the period of the stream (a byte pattern that repeats every L
  bytes), the sync bytes (the constant bytes at that period), a counter or a
  length field after them, a checksum at the end (each kind tried over each
  range, both byte orders) and a guess of the value type from how the bytes vary.

What cannot be known from bytes alone (how many rows and columns, films per
taxel) is left to the person, with the number the frame's values must make.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from devices.decoders.binary import checksum as binary_checksum
from devices.decoders.text import checksum_digits, line_checksum

MIN_LINES = 5
MIN_FRAMES = 5
PRINTABLE = frozenset(range(32, 127)) | {9, 10, 13}
DELIMITERS = ((",", ","), ("\t", "tab"), (";", ";"), ("|", "|"), (None, "whitespace"))


@dataclass
class Proposal:
    """A proposed ``[wire]`` section: its keys, notes for a person, and the values per frame it implies."""

    format: str
    keys: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    values_per_frame: int | None = None
    frame_rate_hz: float | None = None

    def toml(self) -> str:
        """The section as TOML, its notes as comments above it."""
        out = [f"# {n}" for n in self.notes]
        if self.values_per_frame is not None:
            out.append(f"# [device] must describe rows x cols x films = {self.values_per_frame} values per frame"
                       + (f" (e.g. {_shapes(self.values_per_frame)})" if _shapes(self.values_per_frame) else ""))
        if self.frame_rate_hz:
            out.append(f"# and sample_rate_hz = {self.frame_rate_hz:.4g} (the rate frames arrived at)")
        out.append("[wire]")
        out.append(f'format = "{self.format}"')
        for key, value in self.keys.items():
            out.append(f"{key} = {_toml_value(value)}")
        return "\n".join(out) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\t", "\\t") + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _shapes(values: int) -> str:
    """A few rows x cols x films that make ``values`` (up to 64 x 64)."""
    found = []
    for films in (2, 1):
        if values % films:
            continue
        taxels = values // films
        for rows in range(int(np.ceil(np.sqrt(taxels))), 65):  # the squarest, rows along the jaw
            if taxels % rows == 0 and taxels // rows <= 64:
                found.append(f"{rows} x {taxels // rows} x {films}")
                break
    return ", ".join(found)


def propose(data: bytes, arrivals: list[tuple[float, int]] | None = None) -> Proposal | None:
    """A proposal for the bytes a board sent (``arrivals``: (host time s, bytes) of each read), or None."""
    if not data:
        return None
    arrivals = arrivals or []
    if _looks_like_v1(data):
        return Proposal("palpate-v1", notes=["protocol v1 packets (COBS, magic PT, valid CRCs): the board "
                                             "describes itself; no [wire] section is needed"])
    printable = sum(1 for b in data[:65536] if b in PRINTABLE) / min(len(data), 65536)
    if printable >= 0.97:
        return _text(data, arrivals)
    return _binary(data, arrivals)


def _looks_like_v1(data: bytes) -> bool:
    from cobs import cobs

    good = 0
    for run in data.split(b"\x00")[1:-1][:50]:
        try:
            body = cobs.decode(run)
        except cobs.DecodeError:
            continue
        if len(body) >= 22 and body[:2] == b"PT" and struct.unpack_from("<I", body, len(body) - 4)[0] == \
                zlib.crc32(body[:-4]):
            good += 1
    return good >= 3


# ---------------------------------------------------------------- text

def _line_times(data: bytes, arrivals: list[tuple[float, int]], ends: list[int]) -> np.ndarray:
    """The arrival time of each line end (the read that brought its last byte)."""
    if not arrivals:
        return np.arange(len(ends), dtype=float)
    cum = np.cumsum([n for _t, n in arrivals])
    times = np.array([t for t, _n in arrivals])
    idx = np.searchsorted(cum, np.asarray(ends), side="right")
    return times[np.minimum(idx, len(times) - 1)]


def _text(data: bytes, arrivals) -> Proposal | None:
    crlf, lf, cr = data.count(b"\r\n"), data.count(b"\n"), data.count(b"\r")
    if crlf and crlf >= 0.9 * lf:
        ending, term = "crlf", b"\r\n"
    elif lf:
        ending, term = "lf", b"\n"
    elif cr:
        ending, term = "cr", b"\r"
    else:
        return _unbroken(data, arrivals)
    pieces = data.split(term)
    ends, at = [], 0
    for p in pieces:
        at += len(p) + len(term)
        ends.append(at)
    lines, ends = pieces[1:-1], ends[1:-1]  # the first and last may be cut
    if len(lines) < MIN_LINES:
        return None
    times = _line_times(data, arrivals, ends)
    p = Proposal("text", {"line_ending": ending})
    stripped = [ln.strip(b"\r\n") for ln in lines]
    numeric = [_numbers_of(ln) for ln in stripped]
    # a prefix common to the data lines: most lines are no plain numbers (a marker line is a minority)
    words = [ln for ln, n in zip(stripped, numeric, strict=True) if ln and n is None]
    prefix = _common_prefix(words) if len(words) >= 0.8 * len(stripped) else b""
    if prefix:
        p.keys["prefix"] = prefix.decode("ascii", "replace")
        stripped = [ln[len(prefix):] if ln.startswith(prefix) else ln for ln in stripped]
    # a *HH checksum at the end of the lines
    kind = _line_checksum_kind(stripped)
    if kind:
        p.keys["checksum"] = kind
        cut = checksum_digits(kind) + 1
        stripped = [ln[:-cut] if len(ln) > cut and ln[-cut:-cut + 1] == b"*" else ln for ln in stripped]
    delim, name, counts = _delimiter(stripped)
    if delim is False:
        return None
    if name != "whitespace":
        p.keys["delimiter"] = name
    per_line = Counter(c for c in counts if c).most_common(1)[0][0]
    data_rows = [i for i, c in enumerate(counts) if c == per_line]
    tokens = [_split(stripped[i], delim) for i in data_rows]
    integers = all(_is_int(t) for row in tokens for t in row)
    p.keys["number"] = "integer" if integers else "float"
    values = np.array([[float(t) for t in row] for row in tokens])
    # what the non-data lines are: a marker, blank lines, a header at the start
    other = [i for i, c in enumerate(counts) if c != per_line]
    blank = [i for i in other if not stripped[i].strip()]
    markers = [i for i in other if stripped[i].strip()]
    lines_per_frame = 1
    marker = _common_prefix([stripped[i] for i in markers], words=True) if len(markers) >= MIN_FRAMES else b""
    if marker:
        p.keys["frame_marker"] = marker.decode("ascii", "replace")
        lines_per_frame = _mode_gap(markers)
    elif len(blank) >= MIN_FRAMES:
        p.keys["blank_line_between_frames"] = True
        lines_per_frame = _mode_gap(blank)
    elif markers and markers[0] < 3 and len(markers) <= 3:
        p.notes.append(f"{len(markers)} lines at the start are no data (a banner or a header row)")
        p.keys["header_lines"] = markers[-1] + 1
    else:
        lines_per_frame = _burst_lines(times[data_rows]) or 1
        if lines_per_frame > 1:
            p.notes.append(f"lines arrive in bursts of {lines_per_frame}: taken as one frame each (give the "
                           "board a frame marker or a blank line between frames to be sure)")
    # a leading counter or clock in the first column (frames of one line)
    lead = _leading(values[:, 0], times[data_rows]) if lines_per_frame == 1 else None
    if lead:
        p.keys["leading"] = [lead]
        p.notes.append(f"the first value of each line counts like a {lead} column")
    span = float(times[-1] - times[0]) if len(times) > 1 else 0.0
    line_rate = (len(times) - 1) / span if span > 0 else None
    p.keys["values_per_line"] = per_line - (1 if lead else 0)
    p.keys["lines_per_frame"] = lines_per_frame
    p.values_per_frame = p.keys["values_per_line"] * lines_per_frame
    rate = f"{line_rate:.4g} lines/s" if line_rate else "rate unknown"
    p.notes.insert(0, f"text: {len(lines)} lines ({ending}), {rate}, {per_line} "
                      f"{'integers' if integers else 'numbers'} per data line"
                      + (f", delimiter {name}" if name else ""))
    data_rate = len(data_rows) / span if span > 0 else None
    p.frame_rate_hz = data_rate / lines_per_frame if data_rate else None
    return p


def _numbers_of(line: bytes) -> list[float] | None:
    """The numbers of a line split on whitespace or a common delimiter, or None if it is not all numbers."""
    for delim, _name in DELIMITERS:
        parts = _split(line, delim)
        if parts and all(_is_float(t) for t in parts):
            return [float(t) for t in parts]
    return None


def _split(line: bytes, delim: str | None) -> list[bytes]:
    parts = line.split(None if delim is None else delim.encode())
    if parts and not parts[-1].strip():
        parts.pop()
    return [t.strip() for t in parts]


def _is_float(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _is_int(token: bytes) -> bool:
    try:
        int(token)
    except ValueError:
        return False
    return True


def _common_prefix(lines: list[bytes], words: bool = False) -> bytes:
    """The non-numeric start most of ``lines`` share (e.g. b"D:", b"Frame"), or b""."""
    if len(lines) < MIN_LINES:
        return b""
    starts = Counter()
    for ln in lines:
        i = 0
        while i < len(ln) and not (chr(ln[i]).isdigit() or ln[i] in b"+-." or (words and ln[i] in b" \t")):
            i += 1
        if i:
            starts[ln[:i]] += 1
    if not starts:
        return b""
    best, n = starts.most_common(1)[0]
    return best.rstrip(b" \t") if n >= 0.8 * len(lines) else b""


def _line_checksum_kind(lines: list[bytes]) -> str | None:
    """The line checksum (``*HH`` or ``*HHHH``) nearly every line carries and checks, or None."""
    data = [ln for ln in lines if ln.strip()]
    for kind in ("crc16", "xor8", "sum8"):
        cut = checksum_digits(kind) + 1
        marked = [ln for ln in data if len(ln) > cut and ln[-cut:-cut + 1] == b"*"]
        if len(marked) < 0.8 * max(1, len(data)):
            continue
        good = 0
        for ln in marked:
            try:
                good += int(ln[-cut + 1:], 16) == line_checksum(ln[:-cut], kind)
            except ValueError:
                pass
        if good >= 0.9 * len(marked):
            return kind
    return None


def _delimiter(lines: list[bytes]):
    """The delimiter that splits most lines into the same number of numbers: (char, name, counts per line)."""
    best = None
    for delim, name in DELIMITERS:
        counts = []
        for ln in lines:
            parts = _split(ln, delim)
            counts.append(len(parts) if parts and all(_is_float(t) for t in parts) else 0)
        common = Counter(c for c in counts if c).most_common(1)
        if not common:
            continue
        per, n = common[0]
        score = (n, per)
        if per > 1 or delim is None:
            if best is None or score > best[0]:
                best = (score, delim, name, counts)
    if best is None:
        return False, "", []
    return best[1], best[2], best[3]


def _mode_gap(indices: list[int]) -> int:
    """The most common number of lines between consecutive separators (a frame's lines)."""
    gaps = np.diff(indices) - 1
    gaps = gaps[gaps > 0]
    return int(Counter(gaps.tolist()).most_common(1)[0][0]) if len(gaps) else 1


def _burst_lines(times: np.ndarray) -> int | None:
    """Lines per burst when lines arrive in bursts of the same size with pauses between (a slow board's
    multi-line frames), else None."""
    if len(times) < 4 * MIN_FRAMES:
        return None
    steps = np.diff(times)
    if not (steps > 0).any():
        return None
    pause = steps > 4 * np.median(steps[steps > 0]) if np.median(steps) == 0 else steps > 3 * np.median(steps)
    starts = np.flatnonzero(pause)
    if len(starts) < MIN_FRAMES:
        return None
    sizes = Counter(np.diff(starts).tolist())
    size, n = sizes.most_common(1)[0]
    return int(size) if n >= 0.8 * (len(starts) - 1) and size > 1 else None


def _leading(first: np.ndarray, times: np.ndarray) -> str | None:
    """``seq``, ``time_ms`` or ``time_us`` if the frames' first values step like one, else None."""
    if len(first) < MIN_FRAMES:
        return None
    steps = np.diff(first)
    if np.all(steps == 1):
        return "seq"
    span = float(times[-1] - times[0])
    if np.all(steps > 0) and span > 0:
        per_s = float(first[-1] - first[0]) / span
        for name, unit in (("time_ms", 1e3), ("time_us", 1e6)):
            if 0.8 * unit < per_s < 1.25 * unit:
                return name
    return None


def _unbroken(data: bytes, arrivals) -> Proposal | None:
    """Values with no line ends (e.g. tab after each, frames back to back): frames by their pauses."""
    delim, name, _counts = _delimiter([data])
    if delim is False:
        return None
    p = Proposal("text", {"line_ending": "none"})
    if name != "whitespace":
        p.keys["delimiter"] = name
    tokens = _split(data, delim)[1:-1]
    p.keys["number"] = "integer" if all(_is_int(t) for t in tokens) else "float"
    p.notes.append(f"text without line ends: {len(tokens)} values, delimiter {name}")
    if arrivals and len(arrivals) > MIN_FRAMES:
        sizes = Counter(n for _t, n in arrivals[1:-1])
        chunk, _n = sizes.most_common(1)[0]
        values = round(len(tokens) * chunk / max(len(data), 1))
        p.notes.append(f"reads of about {chunk} bytes: about {values} values each; if the board pauses "
                       "between frames that is a frame's values")
    return p


# ---------------------------------------------------------------- binary

def _binary(data: bytes, arrivals) -> Proposal | None:
    buf = np.frombuffer(data, np.uint8)
    period, offset = _period(buf)
    if period is None:
        return None
    n = (len(buf) - offset) // period
    if n < MIN_FRAMES:
        return None
    frames = buf[offset:offset + n * period].reshape(n, period)
    constant = np.all(frames == frames[0], axis=0)
    # the sync: the longest run of constant columns (wrapping around the frame); frames realigned to it
    run_start, run_len = _longest_run(constant)
    start = offset + run_start
    n = (len(buf) - start) // period
    frames = buf[start:start + n * period].reshape(n, period)
    p = Proposal("binary")
    header: list[dict] = []
    sync_len, length = _length_in_run(frames[0, :run_len], period)
    if length is not None:  # a constant length field in the run: the sync is what comes before it
        size, order, covers, _value = length
        header.append({"field": "length", "type": f"uint{8 * size}", "covers": covers})
        p.keys["byte_order"] = "little" if order == "<" else "big"
        at = sync_len + size
    else:
        sync_len = min(run_len, 8)
        at = sync_len
    sync = bytes(frames[0, :sync_len])
    p.keys["sync"] = " ".join(f"{b:02X}" for b in sync)
    # a counter after the sync (two bytes tried first: a u16 counter's low byte alone also counts)
    for size, code in ((2, "uint16"), (1, "uint8")):
        found = False
        for order in ("<", ">"):
            col = frames[:, at:at + size].copy().view(f"{order}u{size}").ravel().astype(np.int64)
            if len(col) > 2 and np.all(np.diff(col) % (1 << (8 * size)) == 1):
                header.append({"field": "seq", "type": code})
                if size > 1:
                    p.keys["byte_order"] = "little" if order == "<" else "big"
                at += size
                found = True
                break
        if found:
            break
    # a checksum at the end
    check = _find_checksum(frames, len(sync), at)
    csize = {"none": 0, "sum8": 1, "xor8": 1, "crc16": 2, "crc16-modbus": 2, "crc32": 4}[check[0]] if check else 0
    values_bytes = period - at - csize
    vtype, order = _value_type(frames[:, at:at + values_bytes])
    if header and "byte_order" in p.keys and p.keys["byte_order"] != order and vtype.endswith(("16", "32")):
        p.notes.append("the counter and the values disagree on byte order: check byte_order")
    p.keys["value_type"] = vtype
    p.keys.setdefault("byte_order", order)
    if header:
        p.keys["header"] = header
    if check:
        p.keys["checksum"] = check[0]
        p.keys["checksum_from"] = check[1]
        if check[2] != p.keys["byte_order"]:
            p.notes.append(f"the checksum is sent {check[2]}-endian, the values {p.keys['byte_order']}-endian: "
                           "Palpate reads both in byte_order")
    size = np.dtype(vtype).itemsize
    p.values_per_frame = values_bytes // size
    p.keys["count"] = p.values_per_frame
    span = (arrivals[-1][0] - arrivals[0][0]) if len(arrivals) > 1 else 0.0
    p.frame_rate_hz = n / span if span > 0 else None
    p.notes.insert(0, f"binary: frames of {period} bytes repeating {n} times; sync {p.keys['sync']}; "
                      f"{values_bytes} bytes of values ({vtype} guessed from how the bytes vary: check it)")
    return p


def _length_in_run(run: np.ndarray, period: int):
    """(bytes of sync before it, (size, byte order, covers, value)) of a length field inside the constant
    run of a frame's bytes that says how long the frame (or the rest of it) is, else (len(run), None)."""
    for at in range(1, len(run)):
        for size in (2, 4, 1):
            if at + size > len(run):
                continue
            for order in ("<", ">"):
                value = int.from_bytes(bytes(run[at:at + size]), "little" if order == "<" else "big")
                rest = period - at - size
                # "rest": the bytes after it up to a checksum of 0, 1, 2 or 4 bytes
                for covers, want in (("frame", period), ("rest", rest), ("rest", rest - 1), ("rest", rest - 2),
                                     ("rest", rest - 4)):
                    if value == want and value > 4:
                        return at, (size, order, covers, value)
    return len(run), None


def _period(buf: np.ndarray) -> tuple[int | None, int]:
    """The period of the stream and where a frame's repeating pattern first occurs.

    For patterns of 4, 3 and 2 bytes, the commonest few: the distance between
    repeats they most often keep, and how much of the capture they cover at it
    (a sync recurs every frame: nearly all of it). The shortest period that
    nearly all of the capture repeats at wins (a pattern in the values may recur
    every few frames, never more often than the frames).
    """
    if len(buf) < 64:
        return None, 0
    found = []
    for width in (4, 3, 2):
        grams = np.zeros(len(buf) - width + 1, np.uint32)
        for j in range(width):
            grams = (grams << 8) | buf[j:len(buf) - width + 1 + j]
        values, counts = np.unique(grams, return_counts=True)
        for g in values[np.argsort(counts)[::-1][:8]]:
            at = np.flatnonzero(grams == g)
            if len(at) < MIN_FRAMES:
                continue
            dist, n = Counter(np.diff(at).tolist()).most_common(1)[0]
            if dist < 4:
                continue
            coverage = n / max((len(buf) - at[0]) / dist - 1, 1)
            found.append((coverage, dist, width, int(at[0])))
    good = [f for f in found if f[0] >= 0.8]
    if not good:
        return None, 0
    _coverage, dist, _width, first = min(good, key=lambda f: (f[1], -f[2], -f[0]))
    return dist, first


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """Start and length of the longest run of True in a circular mask."""
    n = len(mask)
    if mask.all():
        return 0, n
    best = (0, 0)
    for start in range(n):
        if mask[start] and not mask[start - 1]:
            length = 0
            while length < n and mask[(start + length) % n]:
                length += 1
            if length > best[1]:
                best = (start, length)
    return best


def _find_checksum(frames: np.ndarray, sync_len: int, header_end: int):
    """(kind, checksum_from, byte order) of a checksum every frame's last bytes hold, or None."""
    sample = frames[:40]
    for kind, size in (("crc32", 4), ("crc16", 2), ("crc16-modbus", 2), ("sum8", 1), ("xor8", 1)):
        for start_name, start in (("after-sync", sync_len), ("sync", 0), ("values", header_end)):
            for order in ("little", "big"):
                code = {1: "B", 2: "H", 4: "I"}[size]
                fmt = ("<" if order == "little" else ">") + code
                if all(struct.unpack(fmt, bytes(f[-size:]))[0] == binary_checksum(kind, bytes(f[start:-size]))
                       for f in sample):
                    return kind, start_name, order
    return None


def _value_type(values: np.ndarray) -> tuple[str, str]:
    """A guess of (value_type, byte order) from how the bytes of each position vary over the frames."""
    width = values.shape[1]
    if width % 4 == 0 and width:
        for order in ("<", ">"):
            floats = values.copy().view(f"{order}f4")
            finite = np.isfinite(floats)
            if finite.all() and (np.abs(floats) < 1e7).all() and (np.abs(floats) > 1e-3).mean() > 0.5:
                return "float32", "little" if order == "<" else "big"
    if width % 2:
        return ("uint8" if (values > 127).mean() > 0.2 else "int8"), "little"
    spread = np.array([len(np.unique(values[:, j])) for j in range(width)])
    even, odd = spread[0::2].mean(), spread[1::2].mean()
    if max(even, odd) < 1.5 * min(even, odd):  # no high byte stands out: bytes, or noise in every bit
        return "int16", "little"
    high = values[:, 1::2] if odd < even else values[:, 0::2]
    order = "little" if odd < even else "big"
    signed = np.isin(high, (0xFF, 0xFE, 0xFD)).mean() > 0.05 and (high >= 0x80).mean() < 0.6
    return ("int16" if signed else "uint16"), order
