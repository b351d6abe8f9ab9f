"""Overforce: the quasi-static grasp force over the jaw passed the tissue-damage limit."""

from __future__ import annotations

from dataclasses import dataclass

from devices.errors import InvalidValueError
from feedback.alerts.base import (
    AlertKind,
    CuePolicy,
    HopInputs,
    HopResult,
    Note,
    Sound,
    check_positive,
    register,
)


@dataclass(frozen=True)
class OverforceSettings:
    """Raise at ``on_n`` (the limit), clear below ``off_n``.

    Grasper studies find tissue damage from about 15 N of pinch force on small
    jaws (Heijnsdijk et al. 2004: 15-37 N with jaw area); 12 N raises with a
    20 % margin below the lowest of those and is still well above the 3-7 N of
    ordinary grasping. docs/pipeline.md has the reasoning.
    """

    on_n: float = 12.0
    off_n: float = 10.0

    def __post_init__(self) -> None:
        check_positive("overforce", on_n=self.on_n, off_n=self.off_n)
        if self.off_n > self.on_n:
            raise InvalidValueError(f"overforce setting off_n ({self.off_n:g} N) must not exceed "
                                    f"on_n ({self.on_n:g} N)")

    def with_limit(self, on_n: float) -> OverforceSettings:
        """These settings raised at ``on_n`` N, clearing at the same fraction of it as now."""
        return OverforceSettings(on_n=float(on_n), off_n=float(on_n) * self.off_n / self.on_n)


@register
class Overforce(AlertKind):
    name = "overforce"
    title = "overforce"
    value_unit = "N"
    Settings = OverforceSettings
    cue = CuePolicy(Sound("overforce", (Note(660.0, 0.0, 0.08, True), Note(660.0, 0.12, 0.08, True),
                                        Note(660.0, 0.24, 0.08, True))),
                    priority=0, repeat_s=1.0)

    def update(self, hops: HopInputs) -> list[HopResult]:
        st = self.settings
        out: list[HopResult] = []
        for t, dev, force in zip(hops.t_s.tolist(), hops.device_time_s.tolist(),
                                 hops.grasp_force_n.tolist(), strict=True):
            if self._active is None:
                if force >= st.on_n:
                    edge = self.raise_(t, dev, self._above(force), value=force)
                    out.append((edge, (edge,)))
                else:
                    out.append((None, ()))
            elif force >= st.off_n:
                if self.restate_due(t):
                    self.restate(self._above(force), (), force, t)
                out.append((self._active, ()))
            else:
                text = f"grasp force back to {force:.1f} N, below {st.off_n:g} N"
                out.append((None, (self.drop(t, dev, text, value=force),)))
        return out

    def _above(self, force: float) -> str:
        st = self.settings
        if force >= st.on_n:
            return f"grasp force {force:.1f} N, above the {st.on_n:g} N limit"
        return f"grasp force {force:.1f} N, not yet below {st.off_n:g} N (limit {st.on_n:g} N)"
