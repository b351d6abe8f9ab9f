"""Several publications of one session at once (LSL outlets, an OpenIGTLink server).

The session hands its maps to one publisher; the window may have LSL and
OpenIGTLink on together, so it gives the session a ``Publishers`` that hands
everything to each of its members. Qt-free.
"""

from __future__ import annotations

import math


class Publishers:
    """A ``PublisherLike`` of named members (``"lsl"``, ``"igtl"``), each handed everything."""

    def __init__(self) -> None:
        self.members: dict[str, object] = {}
        self.selected: tuple[int, int] | None = None

    def add(self, name: str, publisher) -> None:
        if name in self.members:
            raise ValueError(f"already publishing {name}")
        publisher.select(self.selected)
        self.members[name] = publisher

    def remove(self, name: str) -> None:
        publisher = self.members.pop(name, None)
        if publisher is not None:
            publisher.close()

    def __contains__(self, name: str) -> bool:
        return name in self.members

    def __len__(self) -> int:
        return len(self.members)

    def publish(self, block, maps, map_rate_hz: float) -> None:
        for p in list(self.members.values()):
            p.publish(block, maps, map_rate_hz)

    def marker(self, text: str, **data) -> None:
        for p in list(self.members.values()):
            p.marker(text, **data)

    def event(self, payload: dict) -> None:
        for p in list(self.members.values()):
            p.event(payload)

    def select(self, taxel: tuple[int, int] | None) -> None:
        self.selected = taxel
        for p in list(self.members.values()):
            p.select(taxel)

    def close(self) -> None:
        for name in list(self.members):
            self.remove(name)


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def alert_event(a) -> dict:
    """An alert edge as the events every publication carries (docs/lsl.md's ``alert`` object)."""
    return {"kind": "alert", "alert": str(a.kind), "active": bool(a.active), "text": a.message,
            "t_s": _finite_or_none(a.t_s), "device_time_s": _finite_or_none(a.device_time_s),
            "taxels": [[int(r), int(c)] for r, c in a.taxels], "value": _finite_or_none(a.value),
            "location": None if a.location is None else a.location.as_dict()}


def selection_event(taxel: tuple[int, int] | None) -> dict:
    """A change of the selected taxel as an event."""
    return {"kind": "selection", "taxel": None if taxel is None else list(taxel),
            "text": "no taxel selected" if taxel is None else f"taxel row {taxel[0]}, col {taxel[1]} selected"}
