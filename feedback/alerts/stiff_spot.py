"""Stiff spot: a local region of the contact stiffer than the tissue around it (a lump, a tumour).

Per hop, over the contacted taxels that have a reading (an out-of-range reading
counts at the edge of the measurable range, which makes every contrast a lower
bound):

1. the surrounding tissue is the median modulus of the contacted taxels that
   are not themselves candidates (those below ``contrast_off`` times the lower
   quartile of all), so an inclusion up to three quarters of the contact does
   not raise its own baseline;
2. a taxel is marked when the lower end of its modulus interval is at least
   ``contrast_on`` times the surrounding, and stays marked while its modulus is
   at least ``contrast_off`` times it (hysteresis per taxel);
3. marked taxels that touch (8-neighbours) form regions; only regions of at
   least ``min_area_mm2`` (and ``min_taxels``) count, so one odd taxel never
   raises it;
4. the alert raises once a region has existed ``on_s`` and clears ``off_s``
   after the last one.

Uniform tissue of any stiffness has no taxel twice its own median, so it never
raises this. docs/pipeline.md has the thresholds' basis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from devices.errors import InvalidValueError
from feedback.alerts.base import (
    AlertKind,
    CuePolicy,
    HopInputs,
    HopResult,
    Note,
    Persistence,
    Sound,
    check_positive,
    describe_taxels,
    register,
    taxel_tuple,
)
from feedback.types import Flag

_IN_PLANE = np.zeros((3, 3, 3), dtype=bool)
_IN_PLANE[1] = True  # 8-connectivity within a hop, none across hops


@dataclass(frozen=True)
class StiffSpotSettings:
    """Contrasts (modulus over the surrounding's), area and durations (s)."""

    contrast_on: float = 2.0
    contrast_off: float = 1.6
    min_area_mm2: float = 3.0
    min_taxels: int = 2
    min_surround_taxels: int = 4
    on_s: float = 0.1
    off_s: float = 0.3

    def __post_init__(self) -> None:
        check_positive("stiff_spot", contrast_on=self.contrast_on, contrast_off=self.contrast_off,
                       min_area_mm2=self.min_area_mm2, on_s=self.on_s, off_s=self.off_s)
        if not 1.0 < self.contrast_off <= self.contrast_on:
            raise InvalidValueError("stiff_spot settings need 1 < contrast_off <= contrast_on, got "
                                    f"{self.contrast_off:g} and {self.contrast_on:g}")
        for name in ("min_taxels", "min_surround_taxels"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidValueError(f"stiff_spot setting {name} must be an integer >= 1, got {v!r}")


def readings(hops: HopInputs, modulus_range_kpa: tuple[float, float] | None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(value, lower, usable) ``(k, rows, cols)``: each contacted reading's modulus and interval floor.

    Out-of-range readings count at the edge of the measurable range (softer: its
    floor, stiffer: its ceiling), a bound on the truth in the safe direction.
    """
    flag = hops.flag
    ok = flag == Flag.OK
    value = np.where(ok, hops.modulus_kpa, np.nan)
    lower = np.where(ok, hops.modulus_lo_kpa, np.nan)
    if modulus_range_kpa is not None:
        lo, hi = modulus_range_kpa
        value = np.where(flag == Flag.SOFTER_THAN_MEASURABLE, lo, value)
        stiffer = flag == Flag.STIFFER_THAN_MEASURABLE
        value = np.where(stiffer, hi, value)
        lower = np.where(stiffer, hi, lower)
    usable = hops.contact & np.isfinite(value)
    return value, lower, usable


def _quantile_where(values: np.ndarray, mask: np.ndarray, q: float) -> np.ndarray:
    """Per hop the ``q`` quantile (linear) of ``values`` where ``mask`` (NaN where none), ``(k, rows, cols)``."""
    k = values.shape[0]
    flat = np.where(mask, values, np.inf).reshape(k, -1)
    flat.sort(axis=1)  # the masked-out values last
    n = mask.reshape(k, -1).sum(axis=1)
    pos = q * np.maximum(n - 1, 0)
    below = np.floor(pos).astype(int)
    lo = np.take_along_axis(flat, below[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(flat, np.ceil(pos).astype(int)[:, None], axis=1)[:, 0]
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, lo + (pos - below) * (hi - lo), np.nan)


def _median_where(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per hop the median of ``values`` where ``mask`` (NaN where none), arrays ``(k, rows, cols)``."""
    return _quantile_where(values, mask, 0.5)


@register
class StiffSpot(AlertKind):
    name = "stiff_spot"
    title = "stiff spot"
    value_unit = "x"
    Settings = StiffSpotSettings
    cue = CuePolicy(Sound("stiff_spot", (Note(1320.0, 0.0, 0.06), Note(1760.0, 0.10, 0.06))),
                    priority=4, min_interval_s=2.0, stale_s=1.0)

    def _configure(self) -> None:
        st, ctx = self.settings, self.context
        self._persist = Persistence(ctx.hops(st.on_s), ctx.hops(st.off_s))
        self._min_taxels = ctx.taxels_for_area(st.min_area_mm2, at_least=st.min_taxels)

    def reset(self) -> None:
        super().reset()
        self._persist.reset()
        self._marked: np.ndarray | None = None
        self._region: np.ndarray | None = None  # the described region while raised
        self._spots: np.ndarray | None = None  # ... and all the spots then

    def update(self, hops: HopInputs) -> list[HopResult]:
        st = self.settings
        k = len(hops)
        value, lower, usable = readings(hops, self.context.modulus_range_kpa)
        first = _quantile_where(value, usable, 0.25)
        with np.errstate(invalid="ignore"):
            candidate = usable & (value >= st.contrast_off * first[:, None, None])
        surround = usable & ~candidate
        background = _median_where(value, surround)
        enough = (surround.sum(axis=(1, 2)) >= st.min_surround_taxels) & (background > 0)
        with np.errstate(invalid="ignore"):
            on = usable & (lower >= st.contrast_on * background[:, None, None]) & enough[:, None, None]
            keep = usable & (value >= st.contrast_off * background[:, None, None]) & enough[:, None, None]
        marked = np.empty(on.shape, dtype=bool)
        prev = self._marked if self._marked is not None and self._marked.shape == on.shape[1:] \
            else np.zeros(on.shape[1:], dtype=bool)
        for i in range(k):  # per-taxel hysteresis: a marked taxel stays marked down to contrast_off
            np.copyto(marked[i], on[i])
            marked[i] |= keep[i] & prev
            prev = marked[i]
        self._marked = prev
        if marked.any():
            labels, _ = ndimage.label(marked, structure=_IN_PLANE)
            sizes = np.bincount(labels.ravel())
            sizes[0] = 0
            spots = sizes[labels] >= self._min_taxels
        else:
            labels, sizes, spots = None, None, marked
        has_spot = spots.any(axis=(1, 2))
        out: list[HopResult] = []
        t_s, dev = hops.t_s.tolist(), hops.device_time_s.tolist()
        for i in range(k):
            was = self._active is not None
            now = self._persist.step(bool(has_spot[i]))
            if not now:
                if was:
                    out.append((None, (self._cleared(t_s[i], dev[i], value[i], usable[i], background[i]),)))
                else:
                    out.append((None, ()))
                continue
            if was and not (has_spot[i] and (self.restate_due(t_s[i]) or not np.array_equal(
                    spots[i], self._spots))):
                out.append((self._active, ()))  # raised, nothing new to say (or no region this hop)
                continue
            message, taxels, contrast = self._describe(labels[i], sizes, spots[i], value[i], hops.flag[i],
                                                       background[i])
            if was:
                self.restate(message, taxels, contrast, t_s[i])
                out.append((self._active, ()))
            else:
                edge = self.raise_(t_s[i], dev[i], message, taxels, contrast)
                out.append((edge, (edge,)))
        return out

    def _describe(self, labels, sizes, spots, value, flag, background) -> tuple[str, tuple, float]:
        """Message, taxels and contrast of this hop's spots (the largest one described)."""
        present = np.unique(labels[spots])
        largest = present[np.argmax(sizes[present])]
        region = labels == largest
        self._region = region
        self._spots = spots
        contrast = float(np.median(value[region]) / background)
        lo_limit = self.context.modulus_range_kpa[0] if self.context.modulus_range_kpa else None
        bound = bool((flag[region] == Flag.STIFFER_THAN_MEASURABLE).any()) or (
            lo_limit is not None and background <= lo_limit * (1 + 1e-9))
        if lo_limit is not None and background <= lo_limit * (1 + 1e-9):
            around = f"the surrounding (softer than {_kpa(lo_limit)} kPa)"
        else:
            around = f"the surrounding {_kpa(background)} kPa"
        more = len(present) - 1
        tail = f"; and {more} more spot{'s' if more > 1 else ''}" if more else ""
        text = (f"stiff spot: {'at least ' if bound else ''}{contrast:.1f}x {around}, "
                f"{describe_taxels(taxel_tuple(region))}{tail}")
        return text, taxel_tuple(spots), contrast

    def _cleared(self, t_s, dev, value, usable, background):
        region = self._region if self._region is not None else np.zeros(usable.shape, dtype=bool)
        where = describe_taxels(taxel_tuple(region)).split(" at ", 1)[-1]
        seen = region & usable
        self._region = None
        if seen.any() and math.isfinite(background) and background > 0:
            contrast = float(np.median(value[seen]) / background)
            text = f"stiff spot cleared: {where} now {contrast:.1f}x the surrounding {_kpa(background)} kPa"
            return self.drop(t_s, dev, text, self._active.taxels, contrast)
        return self.drop(t_s, dev, f"stiff spot cleared: no reading at {where} (jaw open or not touching)",
                         self._active.taxels)


def _kpa(x: float) -> str:
    return f"{x:.0f}" if x >= 10 else f"{x:.1f}"
