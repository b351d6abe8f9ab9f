"""Several publications of one session at once (LSL outlets, an OpenIGTLink server).

The session hands its maps to one publisher; the window may have LSL and
OpenIGTLink on together, so it gives the session a ``Publishers`` that hands
everything to each of its members. Qt-free.
"""

from __future__ import annotations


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
