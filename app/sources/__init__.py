"""The source kinds (``sim:``, ``serial:``, ``log:``, ``lsl:``): one registry, read at start-up.

A ``--source`` spec is ``KIND:TARGET``. Each kind is one entry in ``SOURCE_KINDS``
(its name, what its target is, the window mode that shows it, a line of help, the
options it takes) and one module in this package with

    open(backend, target, *, device_file=None, **options) -> app.backend.Opened
    offers(backend) -> list[Offer]          (optional: what the Monitor can pick)

The modules are imported only when a source of theirs is opened, so this file stays
numpy- and Qt-free: ``gui`` and ``screenshot`` refuse a bad spec before loading Qt.
A new kind is a new module and one more entry here; the command lines' help, the
spec parser and the Monitor's picker follow from the table.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from devices.errors import InvalidValueError

DEFAULT_TISSUE = "liver-with-tumour"


@dataclass(frozen=True)
class SourceKind:
    """One kind of source: ``name:TARGET``."""

    name: str
    target: str  # what follows the colon, as help shows it
    mode: str  # the window mode that shows it
    summary: str  # one line for --help and docs
    module: str  # the module with open() (and offers())
    embeds_files: bool = False  # reads with the device file and calibration it carries (a log)
    options: tuple[str, ...] = ()  # open() options beyond device_file (e.g. serial's baudrate)

    @property
    def spec(self) -> str:
        return f"{self.name}:{self.target}"

    def open(self, backend, target: str, **options):
        """The source opened (``app.backend.Opened``); an option this kind does not take is one line."""
        given = {k: v for k, v in options.items() if v is not None}
        unknown = sorted(set(given) - set(self.options) - {"device_file"})
        if unknown:
            raise InvalidValueError(f"--{unknown[0].replace('_', '-')} does not apply to {self.name}: sources")
        if "device_file" in given and self.embeds_files:
            raise InvalidValueError(f"--device-file does not apply to {self.name}: (it reads with the "
                                    "files it embeds)")
        return importlib.import_module(self.module).open(backend, target, **given)

    def offers(self, backend) -> list[Offer]:
        """What of this kind is there to open now (the Monitor's picker); [] if it offers nothing."""
        module = importlib.import_module(self.module)
        scan = getattr(module, "offers", None)
        return list(scan(backend)) if scan is not None else []


@dataclass(frozen=True)
class Offer:
    """A source there to be opened: its spec, a short label and a longer description."""

    spec: str
    label: str
    detail: str = ""


SOURCE_KINDS: tuple[SourceKind, ...] = (
    SourceKind("sim", "NAME|FILE", "training",
               "a simulated tissue or training scenario (a shipped name or a phantom/scenario TOML file)",
               "app.sources.sim"),
    SourceKind("serial", "PATH", "monitor",
               "a sensor board on a serial port or an emulator's link, read as its device file's [wire] says",
               "app.sources.serial", options=("baudrate",)),
    SourceKind("log", "FILE", "review",
               "a recorded .mcap log, replayed with the device file and calibration it embeds",
               "app.sources.log", embeds_files=True),
    SourceKind("lsl", "NAME", "monitor",
               "a Lab Streaming Layer stream of PVDF frames (another palpate, or a program its device file "
               "describes)",
               "app.sources.lsl"),
)
KINDS = {kind.name: kind for kind in SOURCE_KINDS}
SOURCE_SPECS = ", ".join(kind.spec for kind in SOURCE_KINDS[:-1]) + f" or {SOURCE_KINDS[-1].spec}"


def parse_source_spec(spec: str) -> tuple[SourceKind, str]:
    """``KIND:TARGET`` -> (its kind, the target); anything else is one line naming the kinds."""
    name, sep, target = str(spec).partition(":")
    kind = KINDS.get(name)
    if not sep or kind is None or not target:
        raise InvalidValueError(
            f"--source {spec!r}: expected {SOURCE_SPECS} (e.g. sim:{DEFAULT_TISSUE})")
    return kind, target


def source_help(default: str) -> str:
    """``--source``'s help: every kind with its line."""
    kinds = "; ".join(f"{kind.spec}: {kind.summary}" for kind in SOURCE_KINDS)
    return f"{kinds} (default: {default})"
