"""Taxel fault: the health checks (``feedback.health``) mask taxels whose films are dead, stuck, noisy ...

An alarm, because a masked taxel reads nothing: a lump under it would go unseen.
Raised once some taxel has been at fault for ``on_s``, cleared once none has
been for ``off_s``; while raised, a new set of taxels at fault is a raised edge
again (so the log names every taxel when it was found), the alert keeping its
first raise time; each taxel is named with its fault.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feedback.alerts.base import (
    AlertKind,
    CuePolicy,
    HopInputs,
    HopResult,
    Note,
    Persistence,
    Sound,
    check_positive,
    register,
    taxel_tuple,
)
from feedback.health import TaxelFault

FAULT_SOUND = Sound("taxel_fault", (Note(196.0, 0.0, 0.12), Note(147.0, 0.16, 0.2)))  # below the tone's 220-880 Hz
NAMED = 6  # taxels named in a message; more are counted


@dataclass(frozen=True)
class TaxelFaultSettings:
    """Some taxel at fault for ``on_s`` raises it; none for ``off_s`` clears it."""

    on_s: float = 0.25
    off_s: float = 2.0

    def __post_init__(self) -> None:
        check_positive("taxel_fault", on_s=self.on_s, off_s=self.off_s)


def fault_text(codes: np.ndarray) -> str:
    """``"r3c5 gain moved, r0c0 dead"``: the taxels at fault of one hop's codes ``(rows, cols)``."""
    where = np.argwhere(codes != 0)
    named = [f"r{r}c{c} {TaxelFault(int(codes[r, c])).text}" for r, c in where[:NAMED].tolist()]
    more = f" and {len(where) - NAMED} more" if len(where) > NAMED else ""
    return ", ".join(named) + more


@register
class TaxelFaultAlert(AlertKind):
    name = "taxel_fault"
    title = "taxel fault"
    value_unit = "taxels"
    Settings = TaxelFaultSettings
    cue = CuePolicy(FAULT_SOUND, priority=5, min_interval_s=10.0, stale_s=2.0)

    def _configure(self) -> None:
        self._persist = Persistence(self.context.hops(self.settings.on_s), self.context.hops(self.settings.off_s))

    def reset(self) -> None:
        super().reset()
        self._persist.reset()

    def update(self, hops: HopInputs) -> list[HopResult]:
        if hops.sensor_fault is None:
            return [(self._active, ())] * hops.n
        at_fault = hops.sensor_fault != 0
        count = np.add.reduce(at_fault, axis=(1, 2))  # .sum(axis=(1, 2)), one call
        if self._active is None and not self._persist.raised and not count.any():
            self._persist.idle(hops.n)  # not raised and no taxel at fault: nothing to say
            return [(None, ())] * hops.n
        out: list[HopResult] = []
        for i in range(hops.n):
            was = self._active is not None
            now = self._persist.step(bool(count[i]))
            t = float(hops.t_s[i])
            if not now and not was:
                out.append((None, ()))
                continue
            if now and was and (not count[i] or not self.restate_due(t)):
                out.append((self._active, ()))
                continue
            dev = float(hops.device_time_s[i])
            n = int(count[i])
            taxels = taxel_tuple(at_fault[i])
            text = f"{n} taxel{'s' if n != 1 else ''} masked: {fault_text(hops.sensor_fault[i])}" if n else ""
            if not now:
                out.append((None, (self.drop(t, dev, "taxel fault cleared: every taxel reads again", value=0),)))
            elif was and taxels == self._active.taxels:
                self.restate(f"taxel fault: {text}", taxels, n, t)
                out.append((self._active, ()))
            elif was:  # another set of taxels at fault: raised again, naming it (the log's record of each)
                edge = self.raise_(self._active.t_s, dev, f"taxel fault: {text}", taxels, n)
                edge = self.edge(edge.state, t, dev, edge.message, taxels, n)
                out.append((self._active, (edge,)))
            else:
                edge = self.raise_(t, dev, f"taxel fault: {text}", taxels, n)
                out.append((edge, (edge,)))
        return out
