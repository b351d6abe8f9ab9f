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
from feedback.alerts.region_core import stiff_spot_hops
from feedback.types import Flag

# plain ints: numpy compares an array with an IntEnum member several times slower
_OK, _SOFTER, _STIFFER = int(Flag.OK), int(Flag.SOFTER_THAN_MEASURABLE), int(Flag.STIFFER_THAN_MEASURABLE)

_IN_PLANE = np.zeros((3, 3, 3), dtype=bool)
_IN_PLANE[1] = True  # 8-connectivity within a hop, none across hops
_EIGHT = _IN_PLANE[1]  # ... in one hop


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
    cache = hops.__dict__.setdefault("_readings", {})  # stiff_spot and stiff_tissue read the same hops
    got = cache.get(modulus_range_kpa)
    if got is None:
        got = cache[modulus_range_kpa] = _readings(hops, modulus_range_kpa)
    return got


def _readings(hops: HopInputs, modulus_range_kpa: tuple[float, float] | None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    flag = hops.flag
    ok = flag == _OK
    value = np.where(ok, hops.modulus_kpa, np.nan)
    lower = np.where(ok, hops.modulus_lo_kpa, np.nan)
    if modulus_range_kpa is not None:
        lo, hi = modulus_range_kpa
        value = np.where(flag == _SOFTER, lo, value)
        stiffer = flag == _STIFFER
        value = np.where(stiffer, hi, value)
        lower = np.where(stiffer, hi, lower)
    usable = hops.contact & np.isfinite(value)
    return value, lower, usable


def spot_marks(value, lower, usable, prev, contrast_on: float, contrast_off: float, min_surround: int,
               min_taxels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(background ``(k,)``, marked, spots ``(k, rows, cols)``, has a spot ``(k,)``) of the k hops of readings
    (``readings``); ``prev``: the marks of the hop before the first. Each hop's readings sorted here (numpy's
    sort), the rest compiled (``region_core.stiff_spot_hops``)."""
    ascending = np.where(usable, value, np.inf).reshape(value.shape[0], -1)
    ascending.sort(axis=1)  # each hop's usable values, ascending, then the others
    return stiff_spot_hops(value, lower, usable, ascending, prev, contrast_on, contrast_off, min_surround, min_taxels)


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
        self._spots_key: bytes | None = None  # ... as packed bits

    def update(self, hops: HopInputs) -> list[HopResult]:
        st = self.settings
        k = hops.n
        value, lower, usable = readings(hops, self.context.modulus_range_kpa)
        prev = self._marked if self._marked is not None and self._marked.shape == value.shape[1:] \
            else np.zeros(value.shape[1:], dtype=bool)
        # the surrounding, the marks (a marked taxel stays marked down to contrast_off) and the regions of
        # at least min_taxels, every hop (compiled: feedback/alerts/region_core.py)
        background, marked, spots, has_spot = spot_marks(value, lower, usable, prev, st.contrast_on, st.contrast_off,
                                                         st.min_surround_taxels, self._min_taxels)
        self._marked = marked[-1]
        has_spot = has_spot.tolist()
        out: list[HopResult] = []
        t_s, dev = hops.t_s.tolist(), hops.device_time_s.tolist()
        persist = self._persist
        for i in range(k):
            was = self._active is not None
            now = persist.step(has_spot[i])
            if not now:
                if was:
                    out.append((None, (self._cleared(t_s[i], dev[i], value[i], usable[i], background[i]),)))
                else:
                    out.append((None, ()))
                continue
            if was:
                if not has_spot[i]:
                    out.append((self._active, ()))  # raised, no region this hop
                    continue
                if spots[i].tobytes() == self._spots_key and not self.restate_due(t_s[i]):
                    out.append((self._active, ()))  # raised, nothing new to say
                    continue
            message, taxels, contrast = self._describe(marked[i], spots[i], value[i], hops.flag[i],
                                                       background[i], hops.pressure_contrast[i])
            self._spots_key = spots[i].tobytes()
            if was:
                self.restate(message, taxels, contrast, t_s[i])
                out.append((self._active, ()))
            else:
                edge = self.raise_(t_s[i], dev[i], message, taxels, contrast)
                out.append((edge, (edge,)))
        return out

    @staticmethod
    def _what(region, pressure) -> str:
        """Which question it answers: a stiff surface (the force ratio), with the pressure over it."""
        seen = pressure[region]
        seen = seen[np.isfinite(seen)]
        if not seen.size:
            return "a stiff surface (the force ratio)"
        return f"a stiff surface (the force ratio), pressure {float(np.max(seen)):.2f}x uniform tissue's"

    def _describe(self, marked, spots, value, flag, background, i_pressure) -> tuple[str, tuple, float]:
        """Message, taxels and contrast of this hop's spots (the largest one described, the first in row
        order of the largest)."""
        labels, _ = ndimage.label(marked, structure=_EIGHT)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        present = np.flatnonzero(np.bincount(labels[spots]))  # the spots' labels, sorted
        largest = present[np.argmax(sizes[present])]
        region = labels == largest
        self._region = region
        self._spots = spots
        contrast = float(_median(value[region]) / background)
        lo_limit = self.context.modulus_range_kpa[0] if self.context.modulus_range_kpa else None
        bound = bool((flag[region] == _STIFFER).any()) or (
            lo_limit is not None and background <= lo_limit * (1 + 1e-9))
        if lo_limit is not None and background <= lo_limit * (1 + 1e-9):
            around = f"the surrounding (softer than {_kpa(lo_limit)} kPa)"
        else:
            around = f"the surrounding {_kpa(background)} kPa"
        more = len(present) - 1
        tail = f"; and {more} more spot{'s' if more > 1 else ''}" if more else ""
        text = (f"stiff spot: {'at least ' if bound else ''}{contrast:.1f}x {around}, "
                f"{describe_taxels(taxel_tuple(region))}{tail}; {self._what(region, i_pressure)}")
        return text, taxel_tuple(spots), contrast

    def _cleared(self, t_s, dev, value, usable, background):
        region = self._region if self._region is not None else np.zeros(usable.shape, dtype=bool)
        where = describe_taxels(taxel_tuple(region)).split(" at ", 1)[-1]
        seen = region & usable
        self._region = None
        if seen.any() and math.isfinite(background) and background > 0:
            contrast = float(_median(value[seen]) / background)
            text = f"stiff spot cleared: {where} now {contrast:.1f}x the surrounding {_kpa(background)} kPa"
            return self.drop(t_s, dev, text, self._active.taxels, contrast)
        return self.drop(t_s, dev, f"stiff spot cleared: no reading at {where} (jaw open or not touching)",
                         self._active.taxels)


def _median(v: np.ndarray) -> float:
    """``np.median`` of a 1-D array (the same number: the middle one, or the mean of the two), faster."""
    n = v.size
    if n == 0 or np.isnan(v).any():
        return float(np.median(v))
    s = np.sort(v)
    h = n // 2
    return s[h] if n % 2 else (s[h - 1] + s[h]) / 2.0


def _kpa(x: float) -> str:
    return f"{x:.0f}" if x >= 10 else f"{x:.1f}"
