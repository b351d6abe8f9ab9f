"""What a decoder could not use: counted, the first few kept with where and why (``palpate probe`` shows them)."""

from __future__ import annotations

from dataclasses import dataclass

MAX_REJECTS_KEPT = 5
SHOWN_CHARS = 60  # of a rejected line or frame, what a report quotes


@dataclass(frozen=True)
class Reject:
    """One rejected piece of input: where (``line 3``, ``frame at byte 120``), why, and what it held."""

    where: str
    why: str
    text: str = ""

    def __str__(self) -> str:
        shown = f": {self.text!r}" if self.text else ""
        return f"{self.where}: {self.why}{shown}"


class RejectLog:
    """Rejects counted, the first few kept (the probe shows the first and why), the last one's reason."""

    def __init__(self, limit: int = MAX_REJECTS_KEPT) -> None:
        self.limit = limit
        self.first: list[Reject] = []
        self.count = 0
        self.last_error = ""

    def add(self, where: str, why: str, text: str | bytes = "") -> None:
        self.count += 1
        self.last_error = f"{where}: {why}"
        if len(self.first) < self.limit:
            if isinstance(text, bytes | bytearray | memoryview):
                text = bytes(text[:SHOWN_CHARS]).decode("ascii", "backslashreplace")
            self.first.append(Reject(where, why, text[:SHOWN_CHARS]))
