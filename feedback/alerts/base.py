"""What every alert kind is: its settings, its update, its messages, its cue and sound.

An alert kind is one class in one module of this package, decorated with
``@register``; ``alert_kind(name)`` finds it and an unknown name is an error.
The monitor (``feedback.alerts.monitor``) runs every registered kind on the
hops the pipeline closes; the cue decider and the synthesiser read each kind's
``cue`` (and ``clear_cue``) for what to play.

Per block the pipeline hands every kind the same ``HopInputs`` (arrays over the
k hops it closed); a kind does its array work for all k at once and only its
hysteresis hop by hop, and returns per hop what is active and which edges it
made.
"""

from __future__ import annotations

import importlib
import math
import pkgutil
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from devices.errors import InvalidValueError
from feedback.types import Alert, AlertState


@dataclass(frozen=True)
class Note:
    """One beep of a cue: ``freq_hz`` for ``duration_s`` from ``start_s``; ``harsh`` adds odd harmonics."""

    freq_hz: float
    start_s: float
    duration_s: float
    harsh: bool = False


@dataclass(frozen=True)
class Sound:
    """A named one-shot sound: its notes (docs/pipeline.md lists them)."""

    name: str
    notes: tuple[Note, ...]

    @property
    def duration_s(self) -> float:
        return max(n.start_s + n.duration_s for n in self.notes)


@dataclass(frozen=True)
class CuePolicy:
    """When a kind's sound plays.

    ``priority``: lower sounds first when several wait (at most one cue per
    ``CueSettings.min_gap_s``). ``repeat_s``: again this often while the alert
    stays raised (None: once). ``min_interval_s``: a new raise within this long
    of the last one stays silent. ``stale_s``: a cue that could not sound
    within this long is dropped (its moment has passed).
    """

    sound: Sound
    priority: int
    repeat_s: float | None = None
    min_interval_s: float = 0.0
    stale_s: float = math.inf


@dataclass(frozen=True)
class AlertContext:
    """What the kinds need to know of the device, the curve and the classes."""

    hop_s: float
    pitch_mm: float = 1.0
    hardest_class: int | None = None
    hardest_name: str = "hard"
    modulus_range_kpa: tuple[float, float] | None = None  # measurable range of the curve

    def hops(self, seconds: float) -> int:
        """A duration in whole hops, rounded up (never sooner), at least one.

        The relative tolerance keeps 0.3 s at 0.05 s hops at 6 hops, not 7.
        """
        return max(1, math.ceil(seconds / self.hop_s - 1e-9))

    def taxels_for_area(self, area_mm2: float, at_least: int = 1) -> int:
        """How many taxels of this pitch cover ``area_mm2`` (rounded up)."""
        return max(at_least, math.ceil(area_mm2 / (self.pitch_mm * self.pitch_mm) - 1e-9))


@dataclass(frozen=True, eq=False)
class HopInputs:
    """The k hops a block closed, as the pipeline mapped them (arrays ``(k, ...)``).

    ``total_force_n`` is each taxel's quasi-static total-film force (hop mean,
    NaN where the taxel is latched invalid); moduli are NaN without an in-range
    reading, ``flag`` says why; ``pressure_contrast`` is that force over what
    uniform tissue would give there (``feedback.pressure_contrast``).
    """

    t_s: np.ndarray
    device_time_s: np.ndarray
    grasp_force_n: np.ndarray
    total_force_n: np.ndarray
    contact: np.ndarray
    modulus_kpa: np.ndarray
    modulus_lo_kpa: np.ndarray
    flag: np.ndarray
    class_index: np.ndarray
    # the pressure contrast (feedback.pressure_contrast): force over uniform tissue's reference, and its
    # relative standard error; NaN where none (filled so when not given)
    pressure_contrast: np.ndarray | None = None
    pressure_contrast_se: np.ndarray | None = None

    sensor_fault: np.ndarray | None = None  # (k, rows, cols) each taxel's TaxelFault code (feedback/health.py)

    def __post_init__(self) -> None:
        for name in ("pressure_contrast", "pressure_contrast_se"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(np.shape(self.total_force_n), np.nan))
        # k, the number of hops, as a plain attribute: the kinds read it every block, and len() is two calls
        object.__setattr__(self, "n", int(self.t_s.shape[0]))

    def __len__(self) -> int:
        return self.n


RESTATE_S = 0.25  # an active alert's message follows its value at most this often (edges are always exact)

# What a kind's update returns for each hop: the alert active after it (or None) and its edges.
HopResult = tuple[Alert | None, tuple[Alert, ...]]


def check_positive(owner: str, **values: float) -> None:
    """Every value a finite number > 0, else one line naming ``owner`` and the setting."""
    for name, v in values.items():
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise InvalidValueError(f"{owner} setting {name} must be a positive number, got {v!r}")


class AlertKind:
    """Base of every alert kind; subclasses are registered with ``@register``.

    Class attributes: ``name`` (the identifier in logs and ``analyze --json``),
    ``title`` (what messages call it), ``severity`` (``"alarm"`` or
    ``"notice"``), ``value_unit``, ``Settings`` (a frozen dataclass of its
    thresholds, each with a default), ``cue`` and ``clear_cue`` (``CuePolicy``
    or None: silent). ``source_driven`` kinds are raised and cleared by the
    source's state (``set_lost``), not by hops.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    severity: ClassVar[str] = "alarm"
    value_unit: ClassVar[str] = ""
    Settings: ClassVar[type]
    cue: ClassVar[CuePolicy | None] = None
    clear_cue: ClassVar[CuePolicy | None] = None
    source_driven: ClassVar[bool] = False

    def __init__(self, settings, context: AlertContext) -> None:
        self.context = context
        self._active: Alert | None = None
        self.configure(settings)
        self.reset()

    def configure(self, settings) -> None:
        """New settings, effective from the next hop; an active alert stays (it clears by the new ones)."""
        if not isinstance(settings, self.Settings):
            raise InvalidValueError(
                f"alert kind {self.name}: settings must be {self.name}'s Settings, got {type(settings).__name__}")
        self.settings = settings
        self._configure()

    def _configure(self) -> None:
        """Derive what the settings and the context imply (hop counts, areas in taxels)."""

    @property
    def active(self) -> Alert | None:
        """The alert while raised (state raised, its raise time, the current message), else None."""
        return self._active

    def reset(self) -> None:
        """Forget all history (a new stream)."""
        self._active = None

    def update(self, hops: HopInputs) -> list[HopResult]:
        """Advance over k hops; per hop the active alert and the edges made at it."""
        return [(self._active, ())] * hops.n

    def clear(self, t_s: float, device_time_s: float, why: str) -> Alert | None:
        """Clear (if raised) because the state is unknown, saying ``why``; the cleared edge or None."""
        if self._active is None:
            return None
        edge = self.edge(AlertState.CLEARED, t_s, device_time_s, f"{self.title}: {why}",
                         self._active.taxels)
        self.reset()
        return edge

    # helpers for subclasses
    def edge(self, state: AlertState, t_s: float, device_time_s: float, message: str,
             taxels: tuple[tuple[int, int], ...] = (), value: float = math.nan) -> Alert:
        return Alert(self.name, state, float(t_s), message, taxels, float(value), float(device_time_s))

    def raise_(self, t_s: float, device_time_s: float, message: str,
               taxels: tuple[tuple[int, int], ...] = (), value: float = math.nan) -> Alert:
        """Raise now: the edge, and it becomes the active alert."""
        self._active = self.edge(AlertState.RAISED, t_s, device_time_s, message, taxels, value)
        self._restated_s = float(t_s)
        return self._active

    def restate_due(self, t_s: float) -> bool:
        """While raised, whether its message is due to be restated (at most every ``RESTATE_S``)."""
        return self._active is not None and t_s - self._restated_s >= RESTATE_S

    def restate(self, message: str, taxels: tuple[tuple[int, int], ...], value: float, t_s: float) -> None:
        """While raised: the current message, taxels and value (the raise time stays)."""
        a = self._active
        self._restated_s = t_s
        if a is not None and (a.message, a.taxels, a.value) != (message, taxels, value):
            self._active = Alert(a.kind, a.state, a.t_s, message, taxels, float(value), a.device_time_s)

    def drop(self, t_s: float, device_time_s: float, message: str,
             taxels: tuple[tuple[int, int], ...] = (), value: float = math.nan) -> Alert:
        """Clear now: the cleared edge; nothing stays active."""
        self._active = None
        return self.edge(AlertState.CLEARED, t_s, device_time_s, message, taxels, value)


class Persistence:
    """A condition that must hold ``on_hops`` hops in a row to raise and be absent ``off_hops`` to clear."""

    def __init__(self, on_hops: int, off_hops: int) -> None:
        self.on_hops, self.off_hops = int(on_hops), int(off_hops)
        self.reset()

    def reset(self) -> None:
        self.raised = False
        self._run = 0
        self._quiet = 0

    def step(self, condition: bool) -> bool:
        """One hop; returns whether the alert is raised after it."""
        if condition:
            self._run += 1
            self._quiet = 0
        else:
            self._quiet += 1
            self._run = 0
        self.raised = (self._quiet < self.off_hops) if self.raised else (self._run >= self.on_hops)
        return self.raised

    def idle(self, hops: int) -> None:
        """``hops`` steps without the condition while not raised (it stays not raised): ``step(False)``
        that many times, at once."""
        self._quiet += hops
        self._run = 0


def describe_taxels(taxels: Sequence[tuple[int, int]]) -> str:
    """Where a set of taxels is, at a glance: ``"3 taxels at rows 9-11, cols 1-3"``."""
    if not taxels:
        return "no taxel"
    rows = [r for r, _ in taxels]
    cols = [c for _, c in taxels]

    def span(lo: int, hi: int, one: str, many: str) -> str:
        return f"{one} {lo}" if lo == hi else f"{many} {lo}-{hi}"

    n = len(taxels)
    where = (f"{span(min(rows), max(rows), 'row', 'rows')}, "
             f"{span(min(cols), max(cols), 'col', 'cols')}")
    return f"{n} taxel{'s' if n != 1 else ''} at {where}"


def taxel_tuple(mask: np.ndarray) -> tuple[tuple[int, int], ...]:
    """The (row, col) of each True of a ``(rows, cols)`` mask, in row order (``np.argwhere``'s)."""
    if mask.ndim != 2:
        return tuple(map(tuple, np.argwhere(mask).tolist()))
    rows, cols = mask.nonzero()
    return tuple(zip(rows.tolist(), cols.tolist(), strict=True))


# ------------------------------------------------------------------ registry

_KINDS: dict[str, type[AlertKind]] = {}
_LOADED = False


def register(cls: type[AlertKind]) -> type[AlertKind]:
    """Class decorator: make ``cls`` a known alert kind (its name must be new)."""
    for attr in ("name", "title", "Settings"):
        if not hasattr(cls, attr):
            raise TypeError(f"alert kind {cls.__name__} has no {attr}")
    if cls.severity not in ("alarm", "notice"):
        raise TypeError(f"alert kind {cls.name}: severity must be 'alarm' or 'notice'")
    if cls.name in _KINDS and _KINDS[cls.name] is not cls:
        raise TypeError(f"alert kind {cls.name!r} is registered twice")
    _KINDS[cls.name] = cls
    return cls


def _load() -> None:
    """Import every module of this package once, so that every kind has registered itself."""
    global _LOADED
    if _LOADED:
        return
    import feedback.alerts as package

    for info in pkgutil.iter_modules(package.__path__):
        if not info.name.startswith("_") and info.name not in ("base", "monitor"):
            importlib.import_module(f"{package.__name__}.{info.name}")
    _LOADED = True


def alert_kinds() -> tuple[type[AlertKind], ...]:
    """Every registered kind, most urgent first (by cue priority; silent kinds last)."""
    _load()

    def rank(k: type[AlertKind]) -> tuple[int, str]:
        return (k.cue.priority if k.cue is not None else 1000, k.name)

    return tuple(sorted(_KINDS.values(), key=rank))


def alert_kind(name: str) -> type[AlertKind]:
    """The kind called ``name``; an unknown name is an error naming the known ones."""
    _load()
    try:
        return _KINDS[name]
    except (KeyError, TypeError):
        known = ", ".join(k.name for k in alert_kinds())
        raise InvalidValueError(f"unknown alert kind {name!r}; known kinds: {known}") from None


def sounds() -> dict[str, Sound]:
    """Every sound a registered kind can play, by name."""
    out: dict[str, Sound] = {}
    for k in alert_kinds():
        for policy in (k.cue, k.clear_cue):
            if policy is not None:
                out[policy.sound.name] = policy.sound
    return out
