"""A Tekscan ASCII movie (I-Scan, F-Scan, ... "Export ASCII"): its header and its frames, checked line by line.

The layout, as the vendor's software writes it: header lines ``KEY value [unit]``
(``ROWS``, ``COLS``, ``ROW_SPACING 0.127 cm``, ``COL_SPACING``, ``SECONDS_PER_FRAME``,
``UNITS``, and others such as ``SENSOR_TYPE``, ``START_FRAME``, ``NOISE_THRESHOLD``,
``SATURATION_PRESSURE``) up to a line ``ASCII_DATA @@``; then each frame as a
line ``Frame N`` (perhaps with its time in brackets) followed by ROWS lines of
COLS comma-separated values, row by row; a ``B`` is a blank sensel (no sensel
there: a cut-out of the sensor); blank lines between frames. Every problem is one
line naming the file and the line: ``tekscan file x.asf: line 57: 43 values,
expected 44 (COLS)``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, FileValueError

KPA_PER_UNIT = {  # pressure units a movie may be exported in, in kPa
    "kpa": 1.0, "pa": 1e-3, "mpa": 1e3, "psi": 6.894757, "mmhg": 0.1333224, "bar": 100.0, "atm": 101.325,
    "n/cm2": 10.0, "n/cm^2": 10.0, "n/mm2": 1000.0, "n/mm^2": 1000.0, "n/m2": 1e-3,
    "g/cm2": 0.0980665, "g/cm^2": 0.0980665, "kg/cm2": 98.0665, "kg/cm^2": 98.0665,
}
NEWTONS_PER_UNIT = {"n": 1.0, "newtons": 1.0, "kgf": 9.80665, "lbf": 4.448222, "g": 0.00980665}  # a force per sensel
RAW_UNITS = ("raw", "raw sum", "counts", "")
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "inch": 25.4, "inches": 25.4}
_FRAME = re.compile(rb"^\s*frame\s+(\d+)", re.IGNORECASE)
MAX_TAXELS_PER_SIDE = 64


@dataclass
class TekscanMovie:
    """What a movie's header says, checked; ``blank`` is the (rows, cols) mask of blank sensels seen."""

    path: Path
    rows: int
    cols: int
    row_spacing_mm: float
    col_spacing_mm: float
    seconds_per_frame: float
    units: str
    header: dict[str, str]
    data_line: int  # the first line after the header
    blank: np.ndarray = field(default=None)

    @property
    def sensor(self) -> str:
        return self.header.get("SENSOR_TYPE", "").strip('"').strip()

    @property
    def sensel_area_mm2(self) -> float:
        return self.row_spacing_mm * self.col_spacing_mm

    @property
    def kind(self) -> str:
        """"pressure", "force" (per sensel) or "raw" (the sensor's counts, uncalibrated)."""
        u = self.units.lower()
        return "pressure" if u in KPA_PER_UNIT else "force" if u in NEWTONS_PER_UNIT else "raw"

    def newtons_per_unit(self) -> float | None:
        """The force on one sensel of one unit of its values (None for raw counts)."""
        u = self.units.lower()
        if u in KPA_PER_UNIT:
            return KPA_PER_UNIT[u] * 1e3 * self.sensel_area_mm2 * 1e-6
        return NEWTONS_PER_UNIT.get(u)


def _where(path: Path, line: int) -> str:
    return f"tekscan file {path}: line {line}"


def read_header(path: str | Path) -> TekscanMovie:
    """The movie's header, checked: one line naming the line for a missing or malformed key."""
    p = Path(path)
    header: dict[str, str] = {}
    header_lines: dict[str, int] = {}
    data_line = None
    with open(p, "rb") as f:
        for n, raw in enumerate(f, 1):
            line = raw.strip()
            if not line:
                continue
            if line.upper().startswith(b"ASCII_DATA"):
                data_line = n + 1
                break
            if _FRAME.match(line):
                data_line = n
                break
            try:
                text = line.decode("latin-1")
            except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
                text = ""
            key, _, value = text.partition(" ")
            if key.endswith(":"):  # COMMENTS: and the like
                key, value = key[:-1], value
            header[key.upper()] = value.strip()
            header_lines[key.upper()] = n
            if n > 10_000:
                break
    if data_line is None:
        raise FileFormatError(f"tekscan file {p}: no ASCII_DATA @@ line and no Frame line: not a Tekscan "
                              "ASCII movie")
    if not header:
        raise FileFormatError(f"tekscan file {p}: no header before the frames (ROWS, COLS, ...)")

    def need(key: str) -> tuple[str, int]:
        if key not in header:
            raise FileFormatError(f"tekscan file {p}: the header (lines 1-{data_line - 1}) has no {key}")
        return header[key], header_lines[key]

    def whole(key: str, lo: int, hi: int) -> int:
        text, n = need(key)
        try:
            v = int(text.split()[0])
        except (ValueError, IndexError):
            raise FileFormatError(f"{_where(p, n)}: {key} {text!r} is not a whole number") from None
        if not lo <= v <= hi:
            raise FileValueError(f"{_where(p, n)}: {key} {v}: Palpate's arrays have {lo} to {hi} "
                                 f"{key.lower()}")
        return v

    def length_mm(key: str) -> float:
        text, n = need(key)
        parts = text.split()
        try:
            v = float(parts[0])
        except (ValueError, IndexError):
            raise FileFormatError(f"{_where(p, n)}: {key} {text!r} is not a number") from None
        unit = parts[1].lower() if len(parts) > 1 else "mm"
        if unit not in MM_PER_UNIT:
            raise FileFormatError(f"{_where(p, n)}: {key} unit {parts[1]!r} is not one of "
                                  f"{', '.join(MM_PER_UNIT)}")
        if not (math.isfinite(v) and v > 0):
            raise FileValueError(f"{_where(p, n)}: {key} {v:g} must be positive")
        return v * MM_PER_UNIT[unit]

    rows = whole("ROWS", 1, MAX_TAXELS_PER_SIDE)
    cols = whole("COLS", 1, MAX_TAXELS_PER_SIDE)
    row_mm, col_mm = length_mm("ROW_SPACING"), length_mm("COL_SPACING")
    text, n = need("SECONDS_PER_FRAME")
    try:
        spf = float(text.split()[0])
    except (ValueError, IndexError):
        raise FileFormatError(f"{_where(p, n)}: SECONDS_PER_FRAME {text!r} is not a number") from None
    if not (math.isfinite(spf) and 1e-4 <= spf <= 1.0):
        raise FileValueError(f"{_where(p, n)}: SECONDS_PER_FRAME {spf:g}: Palpate reads 1 to 10000 frames "
                             "per second")
    units = header.get("UNITS", "").strip('"').strip()
    known = units.lower() in KPA_PER_UNIT or units.lower() in NEWTONS_PER_UNIT or units.lower() in RAW_UNITS
    if not known:
        where = _where(p, header_lines["UNITS"])
        raise FileValueError(f"{where}: UNITS {units!r} is none Palpate knows (pressure: "
                             f"{', '.join(sorted(KPA_PER_UNIT))}; force: {', '.join(NEWTONS_PER_UNIT)}; raw)")
    return TekscanMovie(p, rows, cols, row_mm, col_mm, spf, units, header, data_line,
                        np.zeros((rows, cols), bool))


def frames(movie: TekscanMovie) -> Iterator[tuple[int, np.ndarray]]:
    """(frame number, values (rows, cols) float64, blank sensels 0) of each frame, in the file's order;
    ``movie.blank`` gathers the blank sensels. A malformed frame is one line naming its line."""
    p, rows, cols = movie.path, movie.rows, movie.cols
    with open(p, "rb") as f:
        for _ in range(movie.data_line - 1):
            f.readline()
        n = movie.data_line - 1
        number = None
        values: list[list[float]] = []
        last = None
        for raw in f:
            n += 1
            line = raw.strip()
            if not line:
                continue
            m = _FRAME.match(line)
            if m:
                if number is not None:
                    yield _whole(p, n, number, values, rows, movie)
                number = int(m.group(1))
                if last is not None and number <= last:
                    raise FileFormatError(f"{_where(p, n)}: frame {number} after frame {last}: frames must "
                                          "come in order")
                last = number
                values = []
                continue
            if number is None:
                raise FileFormatError(f"{_where(p, n)}: values before the first Frame line")
            if len(values) == rows:
                raise FileFormatError(f"{_where(p, n)}: frame {number} has more than {rows} rows (ROWS)")
            values.append(_row(p, n, line, cols))
        if number is not None:
            yield _whole(p, n, number, values, rows, movie)


def _row(p: Path, n: int, line: bytes, cols: int) -> list[float]:
    cells = [c.strip() for c in line.split(b",")]
    if cells and cells[-1] == b"":
        cells.pop()
    if len(cells) != cols:
        raise FileFormatError(f"{_where(p, n)}: {len(cells)} values, expected {cols} (COLS)")
    out = []
    for j, c in enumerate(cells):
        if c.upper() == b"B":
            out.append(math.nan)
            continue
        try:
            v = float(c)
        except ValueError:
            raise FileFormatError(f"{_where(p, n)}: value {j + 1} {c[:20].decode('latin-1')!r} is not a number "
                                  "(or B, a blank sensel)") from None
        if not math.isfinite(v):
            raise FileValueError(f"{_where(p, n)}: value {j + 1} is {v!r}, not a finite number")
        out.append(v)
    return out


def _whole(p: Path, n: int, number: int, values: list[list[float]], rows: int, movie: TekscanMovie):
    if len(values) != rows:
        raise FileFormatError(f"{_where(p, n)}: frame {number} has {len(values)} rows, expected {rows} (ROWS)")
    arr = np.array(values, dtype=np.float64)
    blank = np.isnan(arr)
    movie.blank |= blank
    return number, np.where(blank, 0.0, arr)
