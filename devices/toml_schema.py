"""Declarative schemas for the TOML files Palpate reads (calibration, classes, device, phantom, scenario).

A ``FileSchema`` names the kind of file and its keys; each key is a field
(``Number``, ``Integer``, ``Text``, ``TextList``, ``Boolean``, ``Pair``, ``NumberList``, ``NumberGrid``,
``IntegerList``, ``ByteString``, ``Table``, ``TableList``, ``Variant``) that checks its value
and says what it allows. Checking returns the values as a ``Section`` (a dict
that remembers where it came from), so a loader's checks across keys fail in
the same words::

    DEVICE = FileSchema("device file", {"device": Table({"rows": Integer(1, 64)})})
    doc = DEVICE.load(path)
    doc["device"]["rows"]
    doc["device"].out_of_range("rows", "must be even", 3)

Every problem is one line naming the file, the dotted key and what is allowed:
``device file x.toml: key 'device.rows' must be an integer in [1, 64], got 0``.
A missing key or a value of the wrong type is a ``FileFormatError``; a value
of the right type outside what is allowed is a ``FileValueError`` (both a
``FileFormatError`` and an ``InvalidValueError``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any, NoReturn

import numpy as np

from devices.errors import FileFormatError, FileValueError
from devices.tomlfile import read_toml

REQUIRED: Any = object()  # the default of a key that must be present


class Where:
    """A key's place in a file: ``source`` (kind and path) and the dotted key."""

    def __init__(self, source: str, key: str = "") -> None:
        self.source, self.key = source, key

    def child(self, key: str) -> Where:
        return Where(self.source, f"{self.key}.{key}" if self.key else key)

    def item(self, index: int) -> Where:
        return Where(self.source, f"{self.key}[{index}]")

    def _text(self, what: str, value: Any) -> str:
        got = "" if value is REQUIRED else f", got {value!r}"
        place = f"key '{self.key}' " if self.key else ""
        return f"{self.source}: {place}{what}{got}"

    def malformed(self, what: str, value: Any = REQUIRED) -> NoReturn:
        """The key is missing or holds the wrong type of value."""
        raise FileFormatError(self._text(what, value))

    def out_of_range(self, what: str, value: Any = REQUIRED) -> NoReturn:
        """The key's value has the right type but is not allowed."""
        raise FileValueError(self._text(what, value))


class Field:
    """One key's rule; ``default`` (if not REQUIRED) is used when the key is absent."""

    default: Any = REQUIRED
    what = "a value"

    def check(self, value: Any, at: Where) -> Any:
        raise NotImplementedError


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _range_text(lo, hi, lo_open: bool, hi_open: bool, unit: str) -> str:
    unit = f" {unit}" if unit else ""
    if lo is None and hi is None:
        return f"finite{unit}"
    if hi is None:
        return f"{'>' if lo_open else '>='} {lo:g}{unit}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {hi:g}{unit}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{unit}"


class Number(Field):
    """A finite number (float) within [lo, hi]; ends open on request; NaN only with ``nan_ok``."""

    what = "a number"

    def __init__(self, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False, unit: str = "", default: Any = REQUIRED,
                 nan_ok: bool = False) -> None:
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.unit, self.default, self.nan_ok = unit, default, nan_ok

    @property
    def allowed(self) -> str:
        return _range_text(self.lo, self.hi, self.lo_open, self.hi_open, self.unit)

    def ok(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        lo, hi = self.lo, self.hi
        if lo is not None and (value < lo or (self.lo_open and value == lo)):
            return False
        return not (hi is not None and (value > hi or (self.hi_open and value == hi)))

    def check(self, value: Any, at: Where) -> float:
        if not _is_number(value):
            at.malformed("must be a number", value)
        value = float(value)
        if self.nan_ok and math.isnan(value):
            return value
        if not self.ok(value):
            at.out_of_range(f"must be {self.allowed}", value)
        return value


class Integer(Field):
    what = "an integer"

    def __init__(self, lo: int, hi: int | None = None, *, default: Any = REQUIRED) -> None:
        self.lo, self.hi, self.default = lo, hi, default

    def check(self, value: Any, at: Where) -> int:
        allowed = f"in [{self.lo}, {self.hi}]" if self.hi is not None else f">= {self.lo}"
        if isinstance(value, bool) or not isinstance(value, int):
            at.malformed(f"must be an integer {allowed}", value)
        if value < self.lo or (self.hi is not None and value > self.hi):
            at.out_of_range(f"must be an integer {allowed}", value)
        return value


class Text(Field):
    """A string; ``choices`` lists the only values allowed, ``nonempty`` refuses blank ones."""

    what = "a string"

    def __init__(self, *, default: Any = REQUIRED, choices: tuple[str, ...] | None = None,
                 nonempty: bool = False) -> None:
        self.default, self.choices, self.nonempty = default, choices, nonempty

    def check(self, value: Any, at: Where) -> str:
        if not isinstance(value, str):
            at.malformed("must be a string", value)
        if self.choices is not None and value not in self.choices:
            allowed = ", ".join(repr(c) for c in self.choices)
            at.out_of_range(f"must be {allowed}" if len(self.choices) == 1 else f"must be one of {allowed}",
                            value)
        if self.nonempty and not value.strip():
            at.out_of_range("must not be blank", value)
        return value


class TextList(Field):
    """A list of strings, each one of ``choices``; at most ``max_len`` of them."""

    what = "a list of strings"

    def __init__(self, choices: tuple[str, ...], *, max_len: int = 16, default: Any = REQUIRED) -> None:
        self.choices, self.max_len, self.default = choices, max_len, default

    def check(self, value: Any, at: Where) -> tuple[str, ...]:
        allowed = ", ".join(repr(c) for c in self.choices)
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            at.malformed(f"must be a list of strings, each one of {allowed}", value)
        bad = [v for v in value if v not in self.choices]
        if bad:
            at.out_of_range(f"must list only {allowed}", bad[0])
        if len(value) > self.max_len:
            at.out_of_range(f"must list at most {self.max_len}", value)
        return tuple(value)


class Boolean(Field):
    what = "true or false"

    def __init__(self, *, default: Any = REQUIRED) -> None:
        self.default = default

    def check(self, value: Any, at: Where) -> bool:
        if not isinstance(value, bool):
            at.malformed("must be true or false", value)
        return value


class Pair(Field):
    """Two numbers [a, b], each within the bounds of ``Number``; ``increasing`` asks a < b."""

    what = "a pair of numbers"

    def __init__(self, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 unit: str = "", increasing: bool = False, default: Any = REQUIRED) -> None:
        self.bounds = Number(lo, hi, lo_open=lo_open, unit=unit)
        self.increasing, self.default = increasing, default

    def check(self, value: Any, at: Where) -> tuple[float, float]:
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
            at.malformed("must be a pair of numbers [a, b]", value)
        a, b = float(value[0]), float(value[1])
        if not (self.bounds.ok(a) and self.bounds.ok(b)):
            at.out_of_range(f"must hold two numbers {self.bounds.allowed}", value)
        if self.increasing and not a < b:
            at.out_of_range("must be [lo, hi] with lo < hi", value)
        return a, b


class NumberList(Field):
    """``min_len`` to ``max_len`` numbers [a, b, ...], each within the bounds of ``Number``; a lone number
    is a list of one."""

    what = "a list of numbers"

    def __init__(self, lo: float | None = None, hi: float | None = None, *, min_len: int = 1, max_len: int = 16,
                 lo_open: bool = False, unit: str = "", default: Any = REQUIRED) -> None:
        self.bounds = Number(lo, hi, lo_open=lo_open, unit=unit)
        self.min_len, self.max_len, self.default = min_len, max_len, default

    def check(self, value: Any, at: Where) -> tuple[float, ...]:
        items = [value] if _is_number(value) else value
        if not (isinstance(items, list) and all(_is_number(v) for v in items)):
            at.malformed("must be a number or a list of numbers [a, b]", value)
        if not self.min_len <= len(items) <= self.max_len:
            count = (f"{self.min_len}" if self.min_len == self.max_len else f"{self.min_len} to {self.max_len}")
            at.out_of_range(f"must hold {count} numbers", value)
        out = tuple(float(v) for v in items)
        if not all(self.bounds.ok(v) for v in out):
            at.out_of_range(f"must hold numbers {self.bounds.allowed}", value)
        return out


class NumberGrid(Field):
    """One number or a rectangular array of numbers (rows of a table), as a float64 array."""

    what = "a number or an array of numbers"

    def __init__(self, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 unit: str = "", default: Any = REQUIRED) -> None:
        self.bounds = Number(lo, hi, lo_open=lo_open, unit=unit)
        self.default = default

    def check(self, value: Any, at: Where) -> np.ndarray:
        if _is_number(value):
            arr = np.array(float(value))
        else:
            try:
                arr = np.array(value, dtype=np.float64)
            except (TypeError, ValueError):
                at.malformed("must be a number or an array of rows of numbers", value)
            if arr.ndim != 2 or isinstance(value, bool) or any(
                    isinstance(v, bool) for row in value for v in row):
                at.malformed("must be a number or an array of rows of numbers")
        b = self.bounds
        bad = ~np.isfinite(arr)
        if b.lo is not None:
            bad |= (arr <= b.lo) if b.lo_open else (arr < b.lo)
        if b.hi is not None:
            bad |= arr > b.hi
        if bad.any():
            where = np.argwhere(bad)[0]
            cell = f" at taxel ({where[0]}, {where[1]})" if arr.ndim == 2 else ""
            at.out_of_range(f"must be {b.allowed}{cell}", float(arr[tuple(where)]))
        return arr


class IntegerList(Field):
    """A list of distinct integers >= 0 (indices)."""

    what = "a list of indices"

    def __init__(self, *, default: Any = REQUIRED) -> None:
        self.default = default

    def check(self, value: Any, at: Where) -> tuple[int, ...]:
        if not (isinstance(value, list)
                and all(isinstance(i, int) and not isinstance(i, bool) for i in value)):
            at.malformed("must be a list of integers", value)
        if any(i < 0 for i in value) or len(set(value)) != len(value):
            at.out_of_range("must list distinct indices >= 0", value)
        return tuple(value)


class ByteString(Field):
    """Bytes, written as a list of integers 0..255 or a string of hex pairs ("AA 55", "0xAA 0x55"),
    ``min_len`` to ``max_len`` of them."""

    what = "bytes"

    def __init__(self, min_len: int = 1, max_len: int = 16, *, default: Any = REQUIRED) -> None:
        self.min_len, self.max_len, self.default = min_len, max_len, default

    def check(self, value: Any, at: Where) -> bytes:
        how = 'a list of bytes [0xAA, 0x55] or hex pairs "AA 55"'
        if isinstance(value, str):
            words = value.replace(",", " ").split()
            try:
                out = bytes(int(w, 16) for w in words)
            except ValueError:
                at.malformed(f"must be {how}", value)
            if any(len(w.lower().removeprefix("0x")) > 2 for w in words):
                at.out_of_range(f"must be {how} (each at most 0xFF)", value)
        elif isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            if any(not 0 <= v <= 255 for v in value):
                at.out_of_range(f"must be {how} (each in [0, 255])", value)
            out = bytes(value)
        else:
            at.malformed(f"must be {how}", value)
        if not self.min_len <= len(out) <= self.max_len:
            at.out_of_range(f"must hold {self.min_len} to {self.max_len} bytes", value)
        return out


class Section(dict):
    """Checked values of one table, by key; ``where`` says where the table sits in its file."""

    def __init__(self, values: Mapping[str, Any], where: Where) -> None:
        super().__init__(values)
        self.where = where

    def malformed(self, key: str, what: str, value: Any = REQUIRED) -> NoReturn:
        self.where.child(key).malformed(what, value)

    def out_of_range(self, key: str, what: str, value: Any = REQUIRED) -> NoReturn:
        self.where.child(key).out_of_range(what, value)


class Table(Field):
    """A table of fields. ``closed`` refuses keys it does not name (a typo is then an error)."""

    what = "a table"

    def __init__(self, fields: Mapping[str, Field], *, closed: bool = False, name: str = "",
                 default: Any = REQUIRED) -> None:
        self.fields, self.closed, self.name, self.default = dict(fields), closed, name, default

    def check(self, value: Any, at: Where) -> Section:
        if not isinstance(value, dict):
            at.malformed(f"must be a table [{at.key}]", value)
        if self.closed:
            for key in value:
                if key not in self.fields:
                    takes = ", ".join(sorted(self.fields))
                    at.child(key).malformed(f"is not known ({self.name or 'this table'} takes {takes})")
        out = {}
        for key, field in self.fields.items():
            where = at.child(key)
            if key in value:
                out[key] = field.check(value[key], where)
            elif field.default is not REQUIRED:
                out[key] = field.default
            else:
                if isinstance(field, Table):
                    hint = f" (a table [{where.key}])"
                elif isinstance(field, TableList):
                    hint = f" (one or more [[{where.key}]] tables)"
                else:
                    hint = f" ({self.name} needs it)" if self.name else ""
                where.malformed(f"is missing{hint}")
        return Section(out, at)


class Variant(Field):
    """A table whose fields depend on its ``key`` (e.g. an inclusion's shape).

    ``default_choice``: the option of a table that omits ``key``; ``default``: the
    table an absent key gets (checked as that option's defaults).
    """

    what = "a table"

    def __init__(self, key: str, options: Mapping[str, Table], *, default_choice: str | None = None,
                 default: Any = REQUIRED) -> None:
        self.key, self.options, self.default_choice, self.default = key, dict(options), default_choice, default

    def check(self, value: Any, at: Where) -> Section:
        names = ", ".join(self.options)
        if not isinstance(value, dict):
            at.malformed("must be a table", value)
        if self.key not in value and self.default_choice is not None:
            value = {**value, self.key: self.default_choice}
        if self.key not in value:
            at.child(self.key).malformed(f"is missing (one of {names})")
        choice = value[self.key]
        if choice not in self.options:
            at.child(self.key).out_of_range(f"must be one of {names}", choice)
        return self.options[choice].check(value, at)


class TableList(Field):
    """An array of tables (``[[key]]``), each checked by ``item``, at least ``min_count`` of them."""

    what = "an array of tables"

    def __init__(self, item: Table | Variant, *, min_count: int = 1, default: Any = REQUIRED) -> None:
        self.item, self.min_count, self.default = item, min_count, default

    def check(self, value: Any, at: Where) -> tuple[Section, ...]:
        if not (isinstance(value, list) and all(isinstance(v, dict) for v in value)):
            at.malformed(f"must be an array of tables [[{at.key}]]")
        if len(value) < self.min_count:
            at.malformed(f"needs at least {self.min_count} [[{at.key}]] tables")
        return tuple(self.item.check(v, at.item(i)) for i, v in enumerate(value))


class FileSchema:
    """The schema of one kind of file: ``kind`` starts every message (``"device file"``)."""

    def __init__(self, kind: str, fields: Mapping[str, Field], *, closed: bool = False,
                 name: str = "") -> None:
        self.kind = kind
        self.table = Table(fields, closed=closed, name=name)

    def source(self, path: str | os.PathLike[str]) -> str:
        return f"{self.kind} {path}"

    def check(self, data: Any, path: str | os.PathLike[str]) -> Section:
        """Check an already parsed document (a dict as ``tomllib`` returns it)."""
        return self.table.check(data, Where(self.source(path)))

    def load(self, path: str | os.PathLike[str]) -> Section:
        """Read and check a file."""
        return self.check(read_toml(path, self.kind), path)
