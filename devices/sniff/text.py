"""Sniffing a text board: line ending, prefix, checksum, delimiter, numbers, markers, a leading column, rate."""

from __future__ import annotations

from collections import Counter

import numpy as np

from devices.decoders.text_encoder import checksum_digits, line_checksum
from devices.sniff.proposal import MIN_FRAMES, MIN_LINES, Proposal

DELIMITERS = ((",", ","), ("\t", "tab"), (";", ";"), ("|", "|"), (None, "whitespace"))


def _line_times(data: bytes, arrivals: list[tuple[float, int]], ends: list[int]) -> np.ndarray:
    """The arrival time of each line end (the read that brought its last byte)."""
    if not arrivals:
        return np.arange(len(ends), dtype=float)
    cum = np.cumsum([n for _t, n in arrivals])
    times = np.array([t for t, _n in arrivals])
    idx = np.searchsorted(cum, np.asarray(ends), side="right")
    return times[np.minimum(idx, len(times) - 1)]


def propose_text(data: bytes, arrivals) -> Proposal | None:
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
