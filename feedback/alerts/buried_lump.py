"""Buried lump: the face pressure raised over an ordinary surface (something stiff below it).

The force ratio reads the surface (the top fraction of a millimetre on a 1 mm
face); the pressure contrast (``feedback.pressure_contrast``) reads what the
whole tissue under the jaw carries. Per hop:

1. a taxel is marked when its contrast's log is at least ``z_on`` of its
   standard error above uniform's (the error carries the film noise and the
   reference's own misfit on uniform tissue, ``feedback.pressure_contrast``),
   and stays marked while it is at least ``z_off`` (hysteresis per taxel);
2. marked taxels that touch (8-neighbours) form regions of at least
   ``min_area_mm2`` (and ``min_taxels``);
3. a region whose surface reads stiff (the median modulus of its read taxels at
   least ``surface_contrast`` times the lower quartile of the other read taxels
   in contact, the stiff spot's baseline), or that lies within ``NEAR_STIFF_MM`` of a taxel that does (a stiff
   surface's pressure spreads beyond it), is a stiff surface, the stiff-spot
   alert's; so is a region wholly on the jaw's outermost ring, where the
   reference is least certain; only a region whose
   surface reads ordinary, or is not read (a static grasp gives no ratio), is
   a buried lump: its message says which;
4. the alert raises once a region has existed ``on_s`` and clears ``off_s``
   after the last one; its message places the strongest lump by a peak fitted
   to the face's excess force (``feedback.alerts.lump_location``), with its
   uncertainty, at the jaw's edge when the centre lies off the face.

Uniform tissue, a hinged jaw's wedge, a thickness gradient and the tissue's
edge are in the contrast's reference, so they raise no region; a vessel through
the sheet is stiff at the surface, so it stays the vessel alert's.
docs/pipeline.md ("buried_lump") has the thresholds' basis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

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
from feedback.alerts.lump_location import locate_lump
from feedback.alerts.region_core import lump_hops
from feedback.alerts.stiff_spot import _IN_PLANE, _median, readings
from feedback.pressure_contrast import stiff_surface, surface_baseline_kpa
from feedback.types import AlertLocation

RELOCATE_S = 1.0  # a lump whose taxels stay the same is relocated at most this often (a fit is 2-6 ms)
NEAR_STIFF_MM = 4.0  # a stiff surface's own pressure (a halo) reaches this far beyond it (docs/pipeline.md)


@dataclass(frozen=True)
class BuriedLumpSettings:
    """Significance (standard errors of the contrast), area, surface contrast, durations (s)."""

    z_on: float = 5.0
    z_off: float = 3.0
    min_area_mm2: float = 2.0
    min_taxels: int = 2
    surface_contrast: float = 1.6
    on_s: float = 0.3
    off_s: float = 0.5
    unread_on_s: float = 1.5  # a region whose surface is not read waits this long (a window to read it)

    def __post_init__(self) -> None:
        check_positive("buried_lump", z_on=self.z_on, z_off=self.z_off, min_area_mm2=self.min_area_mm2, surface_contrast=self.surface_contrast,
                       on_s=self.on_s, off_s=self.off_s, unread_on_s=self.unread_on_s)
        if not self.z_off <= self.z_on:
            raise InvalidValueError(f"buried_lump settings need z_off <= z_on, got {self.z_off:g} and {self.z_on:g}")
        if not (isinstance(self.min_taxels, int) and not isinstance(self.min_taxels, bool) and self.min_taxels >= 1):
            raise InvalidValueError(f"buried_lump setting min_taxels must be an integer >= 1, got {self.min_taxels!r}")


@register
class BuriedLump(AlertKind):
    name = "buried_lump"
    title = "buried lump"
    value_unit = "x"
    Settings = BuriedLumpSettings
    # a falling pair (the stiff spot's rises): something below; above the continuous tone's pitches
    cue = CuePolicy(Sound("buried_lump", (Note(1540.0, 0.0, 0.06), Note(1175.0, 0.10, 0.06))),
                    priority=5, min_interval_s=2.0, stale_s=1.0)

    def _configure(self) -> None:
        st, ctx = self.settings, self.context
        self._persist = Persistence(ctx.hops(st.on_s), ctx.hops(st.off_s))
        self._min_taxels = ctx.taxels_for_area(st.min_area_mm2, at_least=st.min_taxels)
        self._unread_hops = ctx.hops(st.unread_on_s)

    def reset(self) -> None:
        super().reset()
        self._persist.reset()
        self._unread_run = 0  # hops in a row with a lump whose surface is not read
        self._marked: np.ndarray | None = None
        self._region: np.ndarray | None = None
        self._said: tuple | None = None
        self._located: tuple | None = None  # (the region's taxels, when, where) of the last fit

    def update(self, hops: HopInputs) -> list[HopResult]:
        st = self.settings
        k = hops.n
        c, se = hops.pressure_contrast, hops.pressure_contrast_se
        with np.errstate(invalid="ignore", divide="ignore"):
            excess = np.log(c)
        prev = self._marked if self._marked is not None and self._marked.shape == c.shape[1:] \
            else np.zeros(c.shape[1:], dtype=bool)
        # the marks (z_on, kept down to z_off) and whether a hop has a region of at least min_taxels off the
        # outer ring, every hop (compiled: feedback/alerts/region_core.py); only then its regions' surfaces
        marked, big_at = lump_hops(excess, se, prev, st.z_on, st.z_off, self._min_taxels)
        self._marked = marked[-1]
        if self._active is None and not self._persist.raised and not big_at.any():
            self._persist.idle(k)  # no lump, none raised: nothing to say at any of the hops
            self._unread_run = 0
            return [(None, ())] * k
        lumps = np.zeros_like(marked)
        read_lump = np.zeros(k, dtype=bool)  # a lump of this hop has its surface read (ordinary)
        labels = None
        if big_at.any():
            labels, _ = ndimage.label(marked, structure=_IN_PLANE)
            sizes = np.bincount(labels.ravel())
            sizes[0] = 0
            big = sizes >= self._min_taxels
            # a region wholly on the jaw's outermost ring is not raised: the reference is least certain there
            inner = np.bincount(labels[:, 1:-1, 1:-1].ravel(), minlength=len(sizes)) > 0
            big &= inner
            big[0] = False
            if big.any():
                value, _lower, usable = readings(hops, self.context.modulus_range_kpa)
                stiff, read = self._surface(labels, big, value, usable, marked)
                # and not a region beside a stiff surface: that is the stiff spot's own pressure, spread
                beside = np.bincount(labels[self._near_stiff_surface(value, usable)].ravel(),
                                     minlength=len(sizes)) > 0
                stiff |= beside
                lumps = big[labels] & ~stiff[labels]
                read_lump = (lumps & read[labels]).any(axis=(1, 2))
        has = lumps.any(axis=(1, 2)).tolist()
        read_lump = read_lump.tolist()
        out: list[HopResult] = []
        t_s, dev = hops.t_s.tolist(), hops.device_time_s.tolist()
        for i in range(k):
            was = self._active is not None
            # a lump whose surface is not read may be a stiff surface the ratio has yet to read: it counts
            # once it has lasted unread_on_s (a static grasp never reads it)
            self._unread_run = self._unread_run + 1 if has[i] and not read_lump[i] else 0
            now = self._persist.step(has[i] and (read_lump[i] or self._unread_run >= self._unread_hops or was))
            if not now:
                out.append((None, (self._cleared(t_s[i], dev[i], c[i]),)) if was else (None, ()))
                continue
            if was and (not has[i] or not self.restate_due(t_s[i])):
                out.append((self._active, ()))
                continue
            message, taxels, contrast, where = self._describe(labels[i], lumps[i], c[i], hops, i)
            if was:
                self.restate(message, taxels, contrast, t_s[i])
            else:
                self.raise_(t_s[i], dev[i], message, taxels, contrast)
            if self._active.location != where:  # the centre as data, beside the message that says it
                self._active = replace(self._active, location=where)
            out.append((self._active, ()) if was else (self._active, (self._active,)))
        return out

    def _near_stiff_surface(self, value, usable) -> np.ndarray:
        """``(k, rows, cols)``: within ``NEAR_STIFF_MM`` of a taxel whose surface reads stiff."""
        stiff = stiff_surface(value, usable, self.settings.surface_contrast)
        reach = max(1, math.ceil(NEAR_STIFF_MM / self.context.pitch_mm - 1e-9))
        return ndimage.binary_dilation(stiff, structure=_IN_PLANE, iterations=reach) if stiff.any() else stiff

    def _surface(self, labels, big, value, usable, marked) -> tuple[np.ndarray, np.ndarray]:
        """Per label: whether its surface reads stiff (its read taxels' median over the others' in contact),
        and whether it is read at all."""
        stiff = np.zeros(big.shape, dtype=bool)
        read_any = np.zeros(big.shape, dtype=bool)
        around = surface_baseline_kpa(value, usable & ~marked)  # (k,) the surface around, as read
        for label in np.flatnonzero(big):
            where = labels == label
            hop = int(np.flatnonzero(where.any(axis=(1, 2)))[0])
            read = value[where & usable]
            base = around[hop]
            if read.size and math.isfinite(base) and base > 0:
                read_any[label] = True
                stiff[label] = _median(read) >= self.settings.surface_contrast * base
        return stiff, read_any

    def _describe(self, labels, lumps, contrast, hops: HopInputs, i: int) -> tuple[str, tuple, float, AlertLocation]:
        """Message, taxels, contrast of this hop's lumps and the strongest one's centre (the one described)."""
        present = np.unique(labels[lumps])
        peaks = [float(np.nanmax(contrast[labels == lab])) for lab in present]
        best = present[int(np.argmax(peaks))]
        region = labels == best
        self._region = region
        peak = max(peaks)
        where = self._locate(region, np.isin(labels, present) & ~region, contrast, hops, i)
        value, _lower, usable = readings(hops, self.context.modulus_range_kpa)
        pitch = self.context.pitch_mm
        read = value[i][region & usable[i]]
        if read.size:
            surface = f"over an ordinary surface ({_kpa(_median(read))} kPa by the force ratio)"
        else:
            surface = "the surface not read (no force-ratio reading there): stiff at or below the surface"
        more = len(present) - 1
        tail = f"; and {more} more" if more else ""
        text = (f"buried lump: pressure {peak:.2f}x uniform tissue's, {surface}, "
                f"{describe_taxels(taxel_tuple(region))}, {where.describe(pitch)}{tail}")
        return text, taxel_tuple(lumps), peak, where.as_alert_location(pitch)

    def _locate(self, region, others, contrast, hops: HopInputs, i: int):
        """The lump's centre (``feedback.alerts.lump_location``; ``others``: the other lumps, left out of the
        fit), refitted when its taxels change and at most every ``RELOCATE_S`` while they do not."""
        t_s = float(hops.t_s[i])
        key = np.packbits(region).tobytes()
        if self._located is not None and self._located[0] == key and t_s - self._located[1] < RELOCATE_S:
            return self._located[2]
        where = locate_lump(region, hops.total_force_n[i], contrast, hops.pressure_contrast_se[i],
                            self.context.pitch_mm, exclude=others)
        self._located = (key, t_s, where)
        return where

    def _cleared(self, t_s, dev, contrast):
        region = self._region if self._region is not None else np.zeros(contrast.shape, dtype=bool)
        where = describe_taxels(taxel_tuple(region)).split(" at ", 1)[-1]
        self._region = None
        seen = region & np.isfinite(contrast)
        if seen.any():
            peak = float(np.nanmax(contrast[seen]))
            return self.drop(t_s, dev, f"buried lump cleared: {where} now {peak:.2f}x uniform tissue's pressure",
                             self._active.taxels, peak)
        return self.drop(t_s, dev, f"buried lump cleared: no pressure contrast at {where} (jaw open or not touching)",
                         self._active.taxels)


def _kpa(x: float) -> str:
    return f"{x:.0f}" if x >= 10 else f"{x:.1f}"
