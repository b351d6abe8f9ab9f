"""The window's settings as declared parameters: one place to add one (Qt-free, 3D Slicer's parameter node).

A ``Parameter`` has a key, a label, a kind (``Choice``, ``Number``, ``Toggle``,
``Fraction``, ``Text``) and a default; ``group`` says where the window shows it
(``"view"``: the View and sound box; a mode's name: that mode's panel; ``""``:
nowhere, only remembered). ``Parameters`` holds the values, checks every change
against the kind, persists it in a store (``QSettings`` or any object with
``value(key, default)``, ``setValue(key, value)`` and ``sync()``) and tells the observers of
that key, which apply it to what they own (the pipeline, the view, the audio
output) at once. To add a setting: declare it in ``PARAMETERS`` and observe its
key where it takes effect; ``app.parameter_form`` builds its widget.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from app.choices import MODES
from app.colour_modes import COLOUR_MODES
from devices.errors import InvalidValueError
from feedback.alerts.overforce import OverforceSettings


@dataclass(frozen=True)
class Choice:
    """One of ``options`` (value, label)."""

    options: tuple[tuple[str, str], ...]

    def parse(self, key: str, value: Any) -> str:
        value = str(value)
        names = [v for v, _ in self.options]
        if value not in names:
            raise InvalidValueError(f"{key} must be one of {', '.join(names)}, got {value!r}")
        return value


@dataclass(frozen=True)
class Number:
    """A finite number in [lo, hi] ``unit``, shown with ``decimals`` decimals."""

    lo: float
    hi: float
    unit: str = ""
    decimals: int = 2

    def parse(self, key: str, value: Any) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InvalidValueError(f"{key} must be a number, got {value!r}") from None
        if not (math.isfinite(v) and self.lo <= v <= self.hi):
            raise InvalidValueError(f"{key} must be {self.lo:g}..{self.hi:g} {self.unit}".rstrip()
                                    + f", got {value!r}")
        return v


@dataclass(frozen=True)
class Fraction(Number):
    """A share 0..1, shown as a slider in percent."""

    lo: float = 0.0
    hi: float = 1.0


@dataclass(frozen=True)
class Toggle:
    """On or off; ``text`` labels the check box."""

    text: str = ""

    def parse(self, key: str, value: Any) -> bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("true", "1", "yes", "on"):
            return True
        if text in ("false", "0", "no", "off", ""):
            return False
        raise InvalidValueError(f"{key} must be true or false, got {value!r}")


@dataclass(frozen=True)
class Text:
    def parse(self, key: str, value: Any) -> str:
        return "" if value is None else str(value)


@dataclass(frozen=True)
class Parameter:
    key: str
    label: str
    kind: Choice | Number | Toggle | Text
    default: Any
    group: str = "view"


OVERFORCE_RANGE_N = (1.0, 500.0)

PARAMETERS = (
    Parameter("colour_mode", "Colour:", Choice(tuple((m.name, m.label) for m in COLOUR_MODES.values())), "class"),
    Parameter("overforce_threshold_n", "Overforce:", Number(*OVERFORCE_RANGE_N, unit="N"),
              OverforceSettings().on_n),
    Parameter("muted", "Sound:", Toggle("mute"), False),
    Parameter("volume", "Volume:", Fraction(), 0.6),
    # off by default: LSL has no authentication (docs/lsl.md); the status line says when it is on
    Parameter("publish_lsl", "Lab streaming:", Toggle("Publish on LSL"), False),
    # off by default too (docs/igtl.md): served on loopback only, OpenIGTLink's port
    Parameter("serve_igtl", "OpenIGTLink:", Toggle("Serve to 3D Slicer"), False),
    # the tool's pose source (docs/igtl.md, "Tool pose in"): igtl:HOST:PORT[/TRANSFORM], jsonl:PATH or lsl:NAME; "" none
    Parameter("pose_source", "Tool pose:", Text(), ""),
    Parameter("jaw_gap_from_pose", "Jaw gap:", Toggle("from the pose's jaw angle"), False),
    Parameter("mode", "", Choice(tuple((m, m) for m in MODES)), "training", group=""),
    Parameter("last_port", "", Text(), "", group=""),  # the Monitor's source, as typed
    Parameter("source_device_files", "", Text(), "{}", group=""),  # JSON: the device file per source spec
)


class Parameters:
    """Current values of ``declared`` parameters, persisted in ``store``, with observers per key."""

    def __init__(self, store, declared: tuple[Parameter, ...] = PARAMETERS) -> None:
        self.store = store
        self.declared = {p.key: p for p in declared}
        self._observers: dict[str, list[Callable[[Any], None]]] = {k: [] for k in self.declared}
        self._values = {k: self._stored(p) for k, p in self.declared.items()}

    def _stored(self, p: Parameter) -> Any:
        """The stored value, or the default where none is stored or it no longer parses."""
        try:
            return p.kind.parse(p.key, self.store.value(p.key, p.default))
        except InvalidValueError:
            return p.default

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def in_group(self, group: str) -> list[Parameter]:
        return [p for p in self.declared.values() if p.group == group]

    def set(self, key: str, value: Any) -> None:
        """Check, store and apply a new value (observers run even if it is unchanged)."""
        p = self.declared[key]
        value = p.kind.parse(key, value)
        self._values[key] = value
        self.store.setValue(key, value)
        for fn in self._observers[key]:
            fn(value)

    def observe(self, key: str, fn: Callable[[Any], None], *, now: bool = True) -> None:
        """Call ``fn(value)`` on every change of ``key`` (and once now, with the current value)."""
        self._observers[key].append(fn)
        if now:
            fn(self._values[key])

    def sync(self) -> None:
        """Write the store to disk now."""
        self.store.sync()
