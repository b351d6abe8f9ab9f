"""CSV frames as ``palpate export --per frame`` writes them, read back as frame blocks.

The header names the columns: ``t_s, frame, seq, device_time_us`` (and
``lsl_time_s`` for a log of an LSL source), then ``r{row}_c{col}_{film}_counts``
for every taxel row by row and every film in order (``rigid``, ``total``; or
``force`` for a force-only sensor); each line is one frame. Read back with the
device the frames came from, the frames are the log's: counts, sequence
numbers, device times and LSL time stamps. Every problem is one line naming the
file and the line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, FileValueError
from devices.types import FILM_NAMES, DeviceInfo, FrameBlock

LEADING = ("t_s", "frame", "seq", "device_time_us")
_COUNT = re.compile(r"^r(\d+)_c(\d+)_([a-z]+)_counts$")
BLOCK_FRAMES = 1000


def shape_of(path: str | Path) -> tuple[int, int, int, bool]:
    """(rows, cols, films, has lsl_time_s) that a CSV's header names; one line if it is not such a header."""
    p = Path(path)
    with open(p, encoding="utf-8", errors="replace") as f:
        header = f.readline().strip().split(",")
    return _columns(p, header)


def _columns(p: Path, header: list[str]) -> tuple[int, int, int, bool]:
    where = f"csv file {p}: line 1"
    lead = list(LEADING) + (["lsl_time_s"] if len(header) > 4 and header[4] == "lsl_time_s" else [])
    if header[:len(lead)] != lead:
        raise FileFormatError(f"{where}: the header must begin {','.join(LEADING)} (as palpate export --per "
                              f"frame writes it), got {','.join(header[:len(lead)])[:80]!r}")
    names = header[len(lead):]
    cells = [_COUNT.match(n) for n in names]
    if not names or not all(cells):
        bad = next((n for n, c in zip(names, cells, strict=True) if not c), "")
        raise FileFormatError(f"{where}: no r<row>_c<col>_<film>_counts columns" +
                              (f" (column {bad!r})" if bad else ""))
    rows = 1 + max(int(c.group(1)) for c in cells)
    cols = 1 + max(int(c.group(2)) for c in cells)
    films = len(names) // max(rows * cols, 1)
    if films not in FILM_NAMES:
        raise FileFormatError(f"{where}: {len(names)} count columns for {rows} x {cols} taxels: not 1 or 2 films")
    want = [f"r{r}_c{c}_{f}_counts" for r in range(rows) for c in range(cols) for f in FILM_NAMES[films]]
    if names != want:
        k = next(i for i, (a, b) in enumerate(zip(names, want, strict=False)) if a != b)
        raise FileFormatError(f"{where}: column {len(lead) + k + 1} is {names[k]!r}, expected {want[k]!r} (taxels "
                              "row by row, each taxel's films in order)")
    return rows, cols, films, len(lead) == 5


def blocks(path: str | Path, info: DeviceInfo) -> Iterator[FrameBlock]:
    """The CSV's frames as blocks of ``info`` (its shape must be the header's), in the file's order."""
    p = Path(path)
    rows, cols, films, lsl = shape_of(p)
    if (rows, cols, films) != info.shape:
        raise FileValueError(f"csv file {p}: its header names {rows} x {cols} x {films} counts, the device file "
                             f"describes {info.rows} x {info.cols} x {info.films}")
    lead = 5 if lsl else 4
    width = lead + rows * cols * films
    buf: list[list[str]] = []
    first_line = 2
    with open(p, encoding="utf-8", errors="replace") as f:
        f.readline()
        for n, line in enumerate(f, 2):
            cells = line.rstrip("\r\n").split(",")
            if cells == [""]:
                continue
            if len(cells) != width:
                raise FileFormatError(f"csv file {p}: line {n}: {len(cells)} values, expected {width}")
            buf.append(cells)
            if len(buf) == BLOCK_FRAMES:
                yield _block(p, first_line, buf, info, lead)
                buf, first_line = [], n + 1
    if buf:
        yield _block(p, first_line, buf, info, lead)


def _block(p: Path, first_line: int, cells: list[list[str]], info: DeviceInfo, lead: int) -> FrameBlock:
    try:
        table = np.array(cells, dtype=object)
        t_s = table[:, 0].astype(np.float64)
        table[:, 1].astype(np.int64)  # the frame's number: checked, not kept (the log numbers its own)
        seq = table[:, 2].astype(np.int64)
        dev = table[:, 3].astype(np.int64)
        lsl = table[:, 4].astype(np.float64) if lead == 5 else None
        counts = table[:, lead:].astype(np.int64)
    except (ValueError, OverflowError):
        _name_the_bad_cell(p, first_line, cells, lead)
        raise
    if not np.isfinite(t_s).all():
        i = int(np.flatnonzero(~np.isfinite(t_s))[0])
        raise FileValueError(f"csv file {p}: line {first_line + i}: t_s is {cells[i][0]!r}, not a finite number")
    bad = (counts < -32768) | (counts > 32767)
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        raise FileValueError(f"csv file {p}: line {first_line + i}: column {lead + j + 1} = {counts[i, j]} is no "
                             "int16 count (-32768..32767)")
    if ((seq < 0) | (seq >= 1 << 32)).any() or (dev < 0).any():
        i = int(np.flatnonzero((seq < 0) | (seq >= 1 << 32) | (dev < 0))[0])
        raise FileValueError(f"csv file {p}: line {first_line + i}: seq or device_time_us out of range")
    n = len(cells)
    host = t_s  # the log's own clock: seconds from its first frame
    return FrameBlock(info, counts.astype(np.int16).reshape(n, *info.shape), seq.astype(np.uint32),
                      dev.astype(np.uint64), host, lsl_time_s=None if lsl is None or np.isnan(lsl).all() else lsl)


def _name_the_bad_cell(p: Path, first_line: int, cells: list[list[str]], lead: int) -> None:
    for i, row in enumerate(cells):
        for j, text in enumerate(row):
            try:
                value = float(text) if j in (0, 4) and j < lead else int(text)
            except (ValueError, OverflowError):
                kind = "a number" if j in (0, 4) and j < lead else "an integer"
                raise FileFormatError(f"csv file {p}: line {first_line + i}: column {j + 1} {text[:20]!r} is not "
                                      f"{kind}") from None
            if isinstance(value, float) and j == 0 and not math.isfinite(value):
                raise FileValueError(f"csv file {p}: line {first_line + i}: t_s is {text!r}, not a finite number")
