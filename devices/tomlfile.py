"""Read a TOML file Palpate was handed (calibration, classes, device, phantom, scenario).

Every way it can fail (missing, a directory, unreadable, not UTF-8, not TOML)
raises one ``FileFormatError`` line that names the file, so the callers only
validate keys.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path

from devices.errors import FileFormatError

MAX_TOML_BYTES = 16 << 20  # far above any Palpate file; a bigger one is not one of ours


def read_toml(path: str | os.PathLike[str], what: str = "") -> dict:
    """Parse ``path`` as TOML; ``what`` (e.g. ``"device file"``) starts the error message."""
    p = Path(path)
    name = f"{what} {p}" if what else str(p)
    try:
        if p.is_dir():
            raise FileFormatError(f"{name}: is a directory, not a file")
        with open(p, "rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise FileFormatError(f"{name}: does not exist") from None
    except OSError as exc:
        raise FileFormatError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    if len(raw) > MAX_TOML_BYTES:
        raise FileFormatError(f"{name}: larger than {MAX_TOML_BYTES >> 20} MiB, not a Palpate TOML file")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise FileFormatError(f"{name}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{name}: not valid TOML ({exc})") from None


class TomlTable:
    """A TOML table read with checks; every error names the file and the dotted key."""

    def __init__(self, data: dict, path: Path, prefix: str = ""):
        self.data, self.path, self.prefix = data, path, prefix

    def _name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def _fail(self, key: str, what: str):
        raise FileFormatError(f"{self.path}: {self._name(key)} {what}")

    def table(self, key: str) -> TomlTable:
        value = self.data.get(key)
        if not isinstance(value, dict):
            self._fail(key, "is missing (expected a table [" + self._name(key) + "])")
        return TomlTable(value, self.path, self._name(key) + ".")

    def tables(self, key: str) -> list[TomlTable]:
        value = self.data.get(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
            self._fail(key, "is missing (expected one or more [[" + self._name(key) + "]] tables)")
        return [TomlTable(v, self.path, f"{self._name(key)}[{i}].") for i, v in enumerate(value)]

    def string(self, key: str, default: str | None = None) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str):
            self._fail(key, "is missing or not a string")
        return value

    def number(self, key: str, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, default: float | None = None, allow_nan: bool = False) -> float:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self._fail(key, "is missing or not a number")
        value = float(value)
        if allow_nan and math.isnan(value):
            return value
        if not math.isfinite(value):
            self._fail(key, f"must be finite, got {value!r}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self._fail(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            self._fail(key, f"must be <= {hi:g}, got {value:g}")
        return value

    def integer(self, key: str, *, lo: int, hi: int | None = None, default: int | None = None) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self._fail(key, "is missing or not an integer")
        if value < lo:
            self._fail(key, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            self._fail(key, f"must be <= {hi}, got {value}")
        return value

    def boolean(self, key: str) -> bool:
        value = self.data.get(key)
        if not isinstance(value, bool):
            self._fail(key, "is missing or not true/false")
        return value

    def pair(self, key: str, *, lo: float = 0.0, hi: float = math.inf) -> tuple[float, float]:
        value = self.data.get(key)
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
            self._fail(key, "is missing or not a pair of numbers [lo, hi]")
        a, b = float(value[0]), float(value[1])
        if not (math.isfinite(a) and math.isfinite(b) and lo <= a < b <= hi):
            bound = f" <= {hi:g}" if math.isfinite(hi) else ""
            self._fail(key, f"must be finite with {lo:g} <= lo < hi{bound}, got {value!r}")
        return a, b

