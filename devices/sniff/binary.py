"""Sniffing a binary board: the period, the sync, a length or counter field, a checksum, the value type."""

from __future__ import annotations

import struct
from collections import Counter

import numpy as np

from devices.decoders.binary import checksum as binary_checksum
from devices.sniff.proposal import MIN_FRAMES, Proposal


def propose_binary(data: bytes, arrivals) -> Proposal | None:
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
