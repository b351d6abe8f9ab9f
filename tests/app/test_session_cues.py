"""Cues nobody plays (``record`` and ``stream`` have no audio) are bounded, not kept for hours."""

from __future__ import annotations

from types import SimpleNamespace

from app.session import MAX_PENDING_CUES, Session
from feedback.types import Cue


def test_cues_nobody_takes_are_bounded_to_the_newest():
    s = Session.__new__(Session)  # only the cue path: no source or pipeline needed
    s.publisher = s.recorder = s.pipeline = None
    s.pending_cues, s.alert_log = [], []
    s.alerts_raised = s.alerts_cleared = 0
    s.history = SimpleNamespace(append=lambda maps: None)
    made = []
    for k in range(10 * MAX_PENDING_CUES):
        cue = Cue("stiff", float(k))
        made.append(cue)
        s._take([SimpleNamespace(cues=(cue,), edges=(), live=False, t_s=float(k))])
    assert len(s.pending_cues) == MAX_PENDING_CUES  # unbounded before: 640 here, 4.5 h of soak 1.4 MB
    assert s.take_cues() == made[-MAX_PENDING_CUES:] and s.pending_cues == []
