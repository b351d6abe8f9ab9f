"""One description of a device, wherever it travels: a field table for ``DeviceInfo``.

``FIELDS`` lists every field of ``DeviceInfo`` once, with its type, its default
for a description written before it existed, and the names older writers gave
it. From the table come all of its forms:

- text (``to_text`` / ``from_text``): one string per key, floats as ``repr``
  so they round-trip exactly; a log's ``palpate.device`` metadata and an LSL
  stream's ``desc/palpate`` element;
- JSON (``to_json`` / ``from_json``): ``palpate probe --json``, ``palpate info --json``;
- HELLO (``HELLO_LAYOUT``): the order and binary type of each field in a
  protocol-v1 HELLO payload (``devices.protocol`` packs and parses it).

A new field of the device is one ``DeviceField`` here (and, if firmware must
send it, its place in ``HELLO_LAYOUT``: a change of the wire protocol).
Per-film values (``volts_per_count``) are one key per film in text
(``volts_per_count_rigid``, ``volts_per_count_total``; ``volts_per_count_force``
for a force-only sensor) and a list in JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from devices.errors import InvalidValueError
from devices.types import FILM_NAMES, DeviceInfo

REQUIRED: Any = object()


@dataclass(frozen=True)
class DeviceField:
    """One field of ``DeviceInfo``: ``kind`` int, float, str or "per_film" (one float per film)."""

    name: str
    kind: str
    default: Any = REQUIRED
    legacy: tuple[str, ...] = ()  # names of the same field in descriptions written before
    hello: str = ""  # its binary type in a HELLO: "u8", "f32", "str8" (u8 length + UTF-8), "f32xfilms"

    def text_items(self, info: DeviceInfo) -> dict[str, str]:
        value = getattr(info, self.name)
        if self.kind == "per_film":
            return {f"{self.name}_{film}": repr(float(v)) for film, v in zip(info.film_names, value, strict=True)}
        return {self.name: _text(value, self.kind)}

    def from_text(self, get: Callable[[str], str | None], films: int, prefix: str) -> Any:
        if self.kind == "per_film":
            keys = [f"{self.name}_{film}" for film in FILM_NAMES[films]]
            raw = [get(k) for k in keys]
            if all(r is not None for r in raw):
                return tuple(_parse(r, "float", prefix + k) for r, k in zip(raw, keys, strict=True))
            for old in self.legacy:  # a JSON list under the field's old name (logs before issue 24)
                text = get(old)
                if text is not None:
                    return _json_list(text, prefix + old)
            missing = next(k for k, r in zip(keys, raw, strict=True) if r is None)
            raise InvalidValueError(f"{prefix}{missing} is missing")
        for key in (self.name, *self.legacy):
            text = get(key)
            if text is not None:
                return _parse(text, self.kind, prefix + key)
        if self.default is REQUIRED:
            raise InvalidValueError(f"{prefix}{self.name} is missing")
        return self.default

    def json_value(self, info: DeviceInfo) -> Any:
        value = getattr(info, self.name)
        return [float(v) for v in value] if self.kind == "per_film" else value

    def from_json(self, data: Mapping[str, Any], prefix: str) -> Any:
        for key in (self.name, *self.legacy):
            if key in data:
                return _json_value(data[key], self.kind, prefix + key)
        if self.default is REQUIRED:
            raise InvalidValueError(f"{prefix}{self.name} is missing")
        return self.default


FIELDS = (
    DeviceField("rows", "int", hello="u8"),
    DeviceField("cols", "int", hello="u8"),
    DeviceField("films", "int", default=2, legacy=("channels",), hello="u8"),
    DeviceField("sample_rate_hz", "float", hello="f32"),
    DeviceField("volts_per_count", "per_film", legacy=("volts_per_count",), hello="f32xfilms"),
    DeviceField("pitch_mm", "float", hello="f32"),
    DeviceField("device_id", "str", default="", hello="str8"),
)
FIELD_NAMES = tuple(f.name for f in FIELDS)
FIELD = {f.name: f for f in FIELDS}
FLAGS = "flags"  # a HELLO byte that is no field of the device: 0
HELLO_LAYOUT = ("rows", "cols", "films", FLAGS, "sample_rate_hz", "volts_per_count", "pitch_mm", "device_id")


def text_keys(films: int) -> tuple[str, ...]:
    """Every text key a description of a device with ``films`` films has."""
    keys: list[str] = []
    for f in FIELDS:
        keys += [f"{f.name}_{film}" for film in FILM_NAMES[films]] if f.kind == "per_film" else [f.name]
    return tuple(keys)


def to_text(info: DeviceInfo) -> dict[str, str]:
    """The device as text, one string per key (exact round trip through ``from_text``)."""
    out: dict[str, str] = {}
    for f in FIELDS:
        out.update(f.text_items(info))
    return out


def from_text(get: Callable[[str], str | None] | Mapping[str, str], prefix: str = "") -> DeviceInfo:
    """A ``DeviceInfo`` from text keys (``get(key)`` -> text or None); one-line ``InvalidValueError``
    naming ``prefix + key`` for a missing or malformed value."""
    lookup = get.get if isinstance(get, Mapping) else get
    films = FIELD["films"].from_text(lookup, 2, prefix)
    if films not in FILM_NAMES:
        raise InvalidValueError(f"{prefix}films = {films!r}: a taxel has 1 or 2 films")
    values = {f.name: f.from_text(lookup, films, prefix) for f in FIELDS}
    return build(values, prefix)


def to_json(info: DeviceInfo) -> dict[str, Any]:
    """The device as a JSON object (``palpate probe --json``, ``palpate info --json``)."""
    return {f.name: f.json_value(info) for f in FIELDS}


def from_json(data: Mapping[str, Any], prefix: str = "") -> DeviceInfo:
    if not isinstance(data, Mapping):
        raise InvalidValueError(f"{prefix or 'device'}: not a JSON object")
    return build({f.name: f.from_json(data, prefix) for f in FIELDS}, prefix)


def films_text(data: Mapping[str, Any]) -> str:
    """A device's films in words, from its JSON form: what a person reads in ``probe`` and ``info``."""
    films = data.get("films", 2)
    names = FILM_NAMES.get(films, ())
    scales = " / ".join(f"{v:.4g}" for v in data.get("volts_per_count", ()))
    what = "1 film (force only)" if films == 1 else f"{films} films ({', '.join(names)})"
    return f"{what}, volts/count {scales}"


def build(values: Mapping[str, Any], prefix: str = "") -> DeviceInfo:
    """``DeviceInfo(**values)``; its range checks as one line starting with ``prefix``."""
    try:
        return DeviceInfo(**{name: values[name] for name in FIELD_NAMES})
    except InvalidValueError as exc:
        raise InvalidValueError(f"{prefix}{exc}" if prefix else str(exc)) from None


def _text(value: Any, kind: str) -> str:
    if kind == "float":
        return repr(float(value))
    return str(value)


def _parse(text: str, kind: str, key: str) -> Any:
    text = str(text)
    if kind == "str":
        return text.strip()
    try:
        value = int(text.strip()) if kind == "int" else float(text.strip())
    except ValueError:
        raise InvalidValueError(f"{key} = {text!r} is not {'a whole number' if kind == 'int' else 'a number'}") \
            from None
    if kind == "float" and not math.isfinite(value):
        raise InvalidValueError(f"{key} = {text!r} is not finite")
    return value


def _json_list(text: str, key: str) -> tuple[float, ...]:
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    return _json_value(value, "per_film", key, shown=text)


def _json_value(value: Any, kind: str, key: str, shown: Any = None) -> Any:
    shown = value if shown is None else shown
    if kind == "per_film":
        if not (isinstance(value, list) and value and all(_is_number(v) for v in value)):
            raise InvalidValueError(f"{key} = {shown!r} is not a list of numbers")
        return tuple(float(v) for v in value)
    if kind == "str":
        if not isinstance(value, str):
            raise InvalidValueError(f"{key} = {shown!r} is not a string")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidValueError(f"{key} = {shown!r} is not a whole number")
        return value
    if not _is_number(value) or not math.isfinite(value):
        raise InvalidValueError(f"{key} = {shown!r} is not a finite number")
    return float(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
