"""The alert monitor: every registered kind, run on the hops the pipeline closes.

``AlertMonitor.update(hops)`` returns, per hop, the alerts active after it and
the edges (raised / cleared) it made, in the kinds' order (most urgent first).
The source's state drives ``sensor_lost`` (``set_sensor_lost``); while the
sensor is lost the hop-driven kinds are unknown and are cleared saying so.
"""

from __future__ import annotations

from dataclasses import dataclass

from feedback.alerts.base import AlertContext, AlertKind, HopInputs, alert_kind, alert_kinds
from feedback.types import Alert

SENSOR_LOST = "sensor_lost"


class AlertSettings:
    """Each kind's settings by kind name; a kind not named keeps its defaults.

    ``AlertSettings(overforce=OverforceSettings(on_n=15.0, off_n=12.5))``; an
    unknown name or settings of the wrong class is an error.
    """

    def __init__(self, **by_kind) -> None:
        self._by_kind: dict[str, object] = {}
        for name, settings in by_kind.items():
            kind = alert_kind(name)
            if not isinstance(settings, kind.Settings):
                from devices.errors import InvalidValueError

                raise InvalidValueError(f"alert settings for {name} must be {kind.Settings.__name__}, "
                                        f"got {type(settings).__name__}")
            self._by_kind[name] = settings

    def of(self, name: str):
        """The settings of kind ``name`` (its defaults unless given)."""
        kind = alert_kind(name)
        return self._by_kind.get(name) or kind.Settings()

    def replace(self, **by_kind) -> AlertSettings:
        return AlertSettings(**{**self._by_kind, **by_kind})

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AlertSettings) and self._by_kind == other._by_kind

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._by_kind)))

    def __repr__(self) -> str:
        return f"AlertSettings({', '.join(f'{k}={v!r}' for k, v in self._by_kind.items())})"


@dataclass(frozen=True)
class AlertUpdate:
    """What an update left active, and the raised/cleared edges it caused."""

    active: tuple[Alert, ...] = ()
    edges: tuple[Alert, ...] = ()


class AlertMonitor:
    """Runs every registered kind; ``context`` says the hop, the pitch and the classes."""

    def __init__(self, settings: AlertSettings | None = None, context: AlertContext | None = None) -> None:
        self.settings = settings or AlertSettings()
        self._build(context or AlertContext(hop_s=0.025))

    def _build(self, context: AlertContext) -> None:
        old = getattr(self, "_kinds", {})
        self.context = context
        self._kinds: dict[str, AlertKind] = {k.name: k(self.settings.of(k.name), context) for k in alert_kinds()}
        if SENSOR_LOST in old:  # a lost sensor stays lost across a new device description
            self._kinds[SENSOR_LOST] = old[SENSOR_LOST]
        self._hop_kinds = [k for k in self._kinds.values() if not k.source_driven]
        self._active: tuple[Alert, ...] = ()
        self._row: tuple | None = None  # the last hop's (active, edges) of each kind, and its update
        self._update: AlertUpdate | None = None

    def set_context(self, context: AlertContext) -> None:
        """A new device (hop, pitch) or classes: every kind starts afresh, a lost sensor stays lost."""
        self._build(context)

    def configure(self, settings: AlertSettings) -> None:
        """New thresholds, effective from the next hop (active alerts clear by the new ones)."""
        self.settings = settings
        for name, kind in self._kinds.items():
            kind.configure(settings.of(name))

    def kind(self, name: str) -> AlertKind:
        """The running instance of kind ``name``."""
        alert_kind(name)  # an unknown name is an error, not a KeyError
        return self._kinds[name]

    def reset(self) -> None:
        """A new stream: forget everything except a lost sensor (which only the source clears)."""
        for kind in self._hop_kinds:
            kind.reset()
        self._refresh()

    @property
    def active(self) -> tuple[Alert, ...]:
        return self._active

    @property
    def sensor_lost(self) -> bool:
        return self._kinds[SENSOR_LOST].active is not None

    def _refresh(self) -> tuple[Alert, ...]:
        now = tuple([k._active for k in self._kinds.values() if k._active is not None])
        if now != self._active:
            self._active = now
        return self._active

    def update(self, hops: HopInputs) -> list[AlertUpdate]:
        """Every hop-driven kind over the k hops; per hop what is active and the edges.

        A hop whose kinds all say what they said at the hop before (the same alerts active, no edge: most
        hops, in whichever block the hop before was) gets the same update as that hop, built once.
        """
        k = hops.n
        lost = [(self._kinds[SENSOR_LOST]._active, ())] * k
        columns = [lost if kind.source_driven else kind.update(hops) for kind in self._kinds.values()]
        out: list[AlertUpdate] = []
        previous, update = self._row, self._update
        for row in zip(*columns, strict=True):  # per hop, each kind's (active, edges), in the kinds' order
            if row != previous:
                active = tuple([a for a, _ in row if a is not None])
                if update is not None and active == update.active:
                    active = update.active  # the same tuple while nothing changes (feedback/cues.py looks)
                update = AlertUpdate(active, tuple([e for _, edges in row for e in edges]))
                previous = row
            out.append(update)
        self._row, self._update = previous, update
        self._refresh()
        return out

    def set_sensor_lost(self, lost: bool, t_s: float, device_time_s: float, reason: str = "") -> AlertUpdate:
        """Raise (``lost``) or clear sensor_lost; losing it clears the others as unknown."""
        edges = []
        if lost:
            for kind in self._hop_kinds:
                edge = kind.clear(t_s, device_time_s, "unknown while the sensor is lost")
                if edge is not None:
                    edges.append(edge)
        edge = self._kinds[SENSOR_LOST].set_lost(lost, t_s, device_time_s, reason)
        if edge is not None:
            edges.append(edge)
        return AlertUpdate(self._refresh(), tuple(edges))

    def clear_all(self, t_s: float, device_time_s: float, why: str) -> AlertUpdate:
        """Clear every active alert (the source was stopped on purpose)."""
        edges = [e for e in (k.clear(t_s, device_time_s, why) for k in self._kinds.values()) if e is not None]
        return AlertUpdate(self._refresh(), tuple(edges))
