"""What the window asks of the library: logs to open, a recording to index, trainees' scores.

Qt-free, so the modes' Logic classes call it and tests drive it without a window.
Each call opens the file and closes it again: the window may stay open for hours
while ``palpate record`` or ``simulate`` add to the same library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from app.library import index_written_log
from app.library.store import Library, trainee_name


@dataclass(frozen=True)
class ProgressPoint:
    """One scored session of a trainee, as the history plot draws it."""

    scored_utc: str
    scenario: str
    hit_rate: float  # hits / targets (1.0 when a scenario has no targets)
    false_marks: int
    localisation_error_mm: float  # NaN without hits


def progress_points(scores: list[dict[str, Any]]) -> list[ProgressPoint]:
    out = []
    for s in scores:
        targets = s["hits"] + s["misses"]
        err = s["localisation_error_mm"]
        out.append(ProgressPoint(s["scored_utc"], s["scenario"],
                                 s["hits"] / targets if targets else 1.0, int(s["false_marks"]),
                                 math.nan if err is None else float(err)))
    return out


class LibraryLink:
    """The library file of ``$PALPATE_LIBRARY`` or the user's data directory, opened per call."""

    def logs(self, text: str = "") -> list[dict[str, Any]]:
        """Indexed logs, newest first, matching ``text`` (path, trial, operator, note, markers...)."""
        with Library(writable=False) as lib:
            return list(reversed(lib.logs(text=text.strip() or None)))

    def index_recording(self, path) -> str | None:
        """Add a log the window just wrote; the warning line if the library could not take it."""
        return index_written_log(path, prog="palpate gui")

    def add_score(self, trainee: str, score: dict[str, Any]) -> None:
        with Library() as lib:
            lib.add_score(trainee, score, via="window")

    def progress(self, trainee: str) -> list[ProgressPoint]:
        """A trainee's scored sessions, oldest first (none for a new trainee)."""
        with Library(writable=False) as lib:
            return progress_points(lib.scores(trainee) or [])

    @staticmethod
    def trainee_name(text: str) -> str:
        return trainee_name(text)
