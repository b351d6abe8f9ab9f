"""Whether a log is intact, and how many frames it lost, counted to the frame.

``account`` works on what reading every chunk found (``ChunkCheck`` per piece
of the data section, in file order) and the number of frames the writer says
it wrote (``palpate.summary``), when the log was closed. Each frame message's
MCAP ``sequence`` is the index of its first frame in the log, so the frames of
a damaged chunk between two readable ones are the jump in that index, exactly;
frames lost at the end of a closed log are what the summary counts beyond the
last readable frame. Without sequences that add up (a writer that does not
follow docs/recording.md) or without a summary (a torn log), losses are
estimated from the timeline and marked inexact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SEQ_MODULUS = 2**32


@dataclass(frozen=True)
class ChunkCheck:
    """One piece of the data section as reading found it."""

    offset: int
    start_ns: int | None  # log time span its header or index gives (None: unknown)
    end_ns: int | None
    damage: str = ""  # why it could not be read; "" when it was
    messages: tuple[tuple[int, int], ...] = ()  # (sequence, frames) of its frame messages
    first_ns: int | None = None  # log time of its first and last readable frame
    last_ns: int | None = None

    @property
    def frames(self) -> int:
        return sum(n for _s, n in self.messages)


@dataclass(frozen=True)
class Loss:
    """Frames lost in one place: how many, from where in the log, and why."""

    time_s: float  # s since the first frame, where the lost frames would have been
    frames: int
    exact: bool
    why: str

    def as_dict(self) -> dict:
        return {"time_s": round(self.time_s, 6), "frames": self.frames, "exact": self.exact,
                "why": self.why}


@dataclass(frozen=True)
class Integrity:
    """What `palpate info` and `analyze` say about a log's completeness (docs/recording.md)."""

    intact: bool
    closed: bool
    frames: int  # frames read
    lost_frames: int  # frames written to the file but not readable, as far as they can be counted
    lost_frames_exact: bool  # False: more may be lost than counted (see ``unknown``)
    written_frames: int | None  # what the writer's summary says it wrote (None: no summary)
    damaged_chunks: int
    lost_bytes: int  # unreadable bytes: damaged ranges passed over plus a torn end
    lost_events: int | None  # events the statistics count but no chunk gave back (None: unknown)
    losses: tuple[Loss, ...] = ()
    problems: tuple[str, ...] = ()
    unknown: str = ""  # what cannot be known about this log, in one line ("" when nothing)

    def as_dict(self) -> dict:
        return {"intact": self.intact, "closed": self.closed, "frames": self.frames,
                "lost_frames": self.lost_frames, "lost_frames_exact": self.lost_frames_exact,
                "written_frames": self.written_frames, "damaged_chunks": self.damaged_chunks,
                "lost_bytes": self.lost_bytes, "lost_events": self.lost_events,
                "losses": [x.as_dict() for x in self.losses], "problems": list(self.problems),
                "unknown": self.unknown}


@dataclass
class _Tally:
    losses: list[Loss] = field(default_factory=list)
    exact: bool = True


def account(checks: list[ChunkCheck], written: int | None, rate_hz: float, first_ns: int) -> _Tally:
    """The frames lost between and after the readable chunks (see the module docstring)."""
    checks = sorted(checks, key=lambda c: c.offset)
    tally = _Tally()
    period_ns = 1e9 / rate_hz
    read = sum(c.frames for c in checks)
    if _sequences_add_up(checks):
        expected = 0
        prev_last = first_ns - period_ns
        pending: list[ChunkCheck] = []
        for c in checks:
            if c.damage:
                pending.append(c)
                continue
            if not c.messages:
                continue
            lost = (c.messages[0][0] - expected) % SEQ_MODULUS
            if lost:
                tally.losses.append(_loss(pending, lost, prev_last + period_ns, first_ns))
            pending = []
            expected = (c.messages[-1][0] + c.messages[-1][1]) % SEQ_MODULUS
            prev_last = c.last_ns if c.last_ns is not None else prev_last
        if written is not None and written > expected:
            tally.losses.append(_loss(pending, written - expected, prev_last + period_ns, first_ns))
        elif pending:
            tally.losses.append(_estimate_tail(pending, first_ns, period_ns))
            tally.exact = False
        return tally
    # no usable sequences: estimate each damaged run from the frames around it
    prev_last = None
    pending = []
    for c in checks:
        if c.damage:
            pending.append(c)
            continue
        if c.first_ns is None:
            continue
        if pending and prev_last is not None:
            n = max(int(round((c.first_ns - prev_last) / period_ns)) - 1, 0)
            tally.losses.append(Loss((prev_last - first_ns) / 1e9, n, False, _why(pending)))
        elif pending:
            tally.losses.append(_estimate_tail(pending, first_ns, period_ns))
        pending = []
        prev_last = c.last_ns
    if pending:
        tally.losses.append(_estimate_tail(pending, first_ns, period_ns))
    tally.exact = False
    if written is not None:  # the total is known even where the places are estimated
        counted = sum(x.frames for x in tally.losses)
        missing = max(written - read, 0)
        if counted != missing and tally.losses:
            last = tally.losses[-1]
            tally.losses[-1] = Loss(last.time_s, max(last.frames + missing - counted, 0), False,
                                    last.why)
        elif missing and not tally.losses:
            tally.losses.append(Loss(0.0, missing, False, "frames the summary counts but no chunk holds"))
        tally.exact = True
    return tally


def _sequences_add_up(checks: list[ChunkCheck]) -> bool:
    """True when each frame message's sequence is the index of its first frame (docs/recording.md)."""
    good = [c for c in checks if not c.damage and c.messages]
    if not good:
        return True
    if not checks[0].damage and checks[0].messages and checks[0].messages[0][0] != 0:
        return False
    for c in good:
        for (s, n), (s2, _n2) in zip(c.messages, c.messages[1:], strict=False):
            if (s + n) % SEQ_MODULUS != s2:
                return False
    return True


def _why(pending: list[ChunkCheck]) -> str:
    if not pending:
        return "frames missing from the sequence without a damaged chunk"
    whys = [c.damage for c in pending]
    return whys[0] if len(whys) == 1 else f"{whys[0]} (and {len(whys) - 1} more damaged)"


def _loss(pending: list[ChunkCheck], frames: int, after_ns: float, first_ns: int) -> Loss:
    """An exact loss, placed at the damaged chunk's start or just after the last frame read."""
    at = pending[0].start_ns if pending and pending[0].start_ns is not None else after_ns
    return Loss(max((at - first_ns) / 1e9, 0.0), frames, True, _why(pending))


def _estimate_tail(pending: list[ChunkCheck], first_ns: int, period_ns: float) -> Loss:
    """At least the frames the damaged chunks' headers span (a message holds one or more)."""
    spans = [(c.start_ns, c.end_ns) for c in pending if c.start_ns is not None]
    n = sum(int(round((b - a) / period_ns)) + 1 for a, b in spans)
    t = ((spans[0][0] - first_ns) / 1e9) if spans else 0.0
    return Loss(max(t, 0.0), n, False, _why(pending) + "; at least this many, from its header")
