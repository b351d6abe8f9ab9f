"""Stiff tissue, a notice: (nearly) the whole contact reads in the hardest softness class.

Not an alarm and silent: a jaw full of hard tissue (a rubber sample, a fibrotic
organ) is worth saying, but it is not a lump in softer tissue (that is
``stiff_spot``, which uniform tissue never raises).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback.alerts.base import (
    AlertKind,
    HopInputs,
    HopResult,
    Persistence,
    check_positive,
    register,
)
from feedback.alerts.stiff_spot import readings
from feedback.types import Flag

_STIFFER = int(Flag.STIFFER_THAN_MEASURABLE)  # a plain int compares faster


@dataclass(frozen=True)
class StiffTissueSettings:
    """At least ``min_fraction`` of at least ``min_taxels`` contacted readings hard, for ``on_s``."""

    min_fraction: float = 0.9
    min_taxels: int = 4
    on_s: float = 0.5
    off_s: float = 0.5

    def __post_init__(self) -> None:
        check_positive("stiff_tissue", min_fraction=self.min_fraction, on_s=self.on_s, off_s=self.off_s)
        if self.min_fraction > 1:
            raise InvalidValueError(f"stiff_tissue setting min_fraction must be at most 1, got {self.min_fraction:g}")
        if not (isinstance(self.min_taxels, int) and not isinstance(self.min_taxels, bool) and self.min_taxels >= 1):
            raise InvalidValueError(f"stiff_tissue setting min_taxels must be an integer >= 1, got {self.min_taxels!r}")


@register
class StiffTissue(AlertKind):
    name = "stiff_tissue"
    title = "stiff tissue"
    severity = "notice"
    value_unit = "kPa"
    Settings = StiffTissueSettings

    def _configure(self) -> None:
        self._persist = Persistence(self.context.hops(self.settings.on_s), self.context.hops(self.settings.off_s))

    def reset(self) -> None:
        super().reset()
        self._persist.reset()

    def update(self, hops: HopInputs) -> list[HopResult]:
        st, ctx = self.settings, self.context
        value, _lower, usable = readings(hops, ctx.modulus_range_kpa)
        hardest = ctx.hardest_class
        hard = usable & (hops.flag == _STIFFER)
        if hardest is not None:
            hard |= usable & (hops.class_index == hardest)
        n = np.add.reduce(usable, axis=(1, 2))  # .sum(axis=(1, 2)), one call
        n_hard = np.add.reduce(hard, axis=(1, 2))
        whole = (n >= st.min_taxels) & (n_hard >= st.min_fraction * np.maximum(n, 1))
        if self._active is None and not self._persist.raised and not whole.any():
            self._persist.idle(hops.n)  # not raised and no hop that could raise it: nothing to say
            return [(None, ())] * hops.n
        out: list[HopResult] = []
        for i in range(hops.n):
            was = self._active is not None
            now = self._persist.step(bool(whole[i]))
            t = float(hops.t_s[i])
            if not now and not was:
                out.append((None, ()))
                continue
            if now and was and not self.restate_due(t):
                out.append((self._active, ()))
                continue
            if n[i]:
                median = float(np.median(value[i][usable[i]]))
                text = (f"{int(n_hard[i])} of {int(n[i])} contacted taxels read {ctx.hardest_name} "
                        f"(median {median:.0f} kPa)")
            else:
                median, text = float("nan"), "no reading (jaw open or not touching)"
            dev = float(hops.device_time_s[i])
            if not now:
                out.append((None, (self.drop(t, dev, f"stiff tissue cleared: {text}", value=median),)))
            elif was:
                self.restate(f"stiff tissue: {text}", (), median, t)
                out.append((self._active, ()))
            else:
                edge = self.raise_(t, dev, f"stiff tissue: {text}", value=median)
                out.append((edge, (edge,)))
        return out
