"""Wire formats of serial boards: each one module of this package, found by its name.

A device file's ``[wire]`` section says how a board sends its frames
(docs/protocol.md, "Boards"): ``format = "palpate-v1"`` (the default, Palpate's
own protocol), ``"text"`` (lines of numbers) or ``"binary"`` (fixed frames after
sync bytes). A format module defines ``NAME``, ``TABLE`` (its keys, in the one
schema of ``devices.toml_schema``) and ``WIRE``, the class a checked section
becomes for a device; a wire makes the ``decoder`` the serial source reads with
and the ``encoder`` the emulator (and the tests) write with. A new format is a
new module here: nothing else changes.

Every decoder keeps the same contract (``Decoder``): bytes in any chunks in,
events out (``DeviceInfo``, ``FrameBlock``, ``StatusMessage``), and counters of
what it could not use.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType
from typing import Protocol

from devices.rejects import RejectLog
from devices.toml_schema import Section, Variant
from devices.types import DeviceInfo

DEFAULT_FORMAT = "palpate-v1"


class Decoder(Protocol):
    """Bytes in, events and counted faults out (``StreamDecoder`` and ``FrameDecoder`` keep it).

    ``feed(chunk, host_time_s)`` decodes a chunk (any length, any split) and
    returns events in arrival order. Counters: ``packets`` (units parsed whole),
    ``frames`` (delivered), ``corrupt`` (rejected; ``rejects`` keeps the first few
    with where and why), ``dropped`` (frames lost on the link), of which
    ``dropped_inferred`` from timing, ``skipped_before_hello``; ``last_error``
    says why the last reject was; ``report()`` what else the format counts.
    ``last_seq`` is the device's counter on the newest frame (None: it has none) modulo
    ``seq_modulus``: what a reconnect's join counts what it did not read from.
    """

    info: DeviceInfo | None
    packets: int
    frames: int
    dropped: int
    dropped_inferred: int
    skipped_before_hello: int
    rejects: RejectLog
    last_seq: int | None
    seq_modulus: int

    @property
    def corrupt(self) -> int: ...

    @property
    def last_error(self) -> str: ...

    def feed(self, chunk: bytes, host_time_s: float) -> list: ...

    def report(self) -> dict: ...


def _formats() -> dict[str, ModuleType]:
    out = {}
    for info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "WIRE"):
            out[module.NAME] = module
    return dict(sorted(out.items(), key=lambda kv: kv[0] != DEFAULT_FORMAT))


FORMATS = _formats()
FORMAT_NAMES = tuple(FORMATS)
WIRE_SECTION = Variant("format", {name: m.TABLE for name, m in FORMATS.items()}, default_choice=DEFAULT_FORMAT)


def wire_for(section: Section, info: DeviceInfo):
    """The wire of a checked ``[wire]`` section for device ``info`` (cross-key checks name the key)."""
    return FORMATS[section["format"]].WIRE(section, info)


def default_wire(info: DeviceInfo):
    """Protocol v1 with its defaults: the wire of a device file without ``[wire]``."""
    from devices.toml_schema import Where

    return wire_for(WIRE_SECTION.check({}, Where("defaults", "wire")), info)
