"""A sensor's health over a stream of maps: each taxel's faults, and each film's offset drift.

What ``palpate analyze --json`` reports per taxel and in its ``health`` summary, and
what a session's log records of its sensor at the end (the ``health`` event that
the library's device history reads, docs/library.md): the taxels masked and how,
and the drift rate of each film, from the offsets the health stage tracks against
the neighbours out of contact (``TactileMap.offset_counts``, feedback/health.py), and
the drift compensation's offsets applied (``TactileMap.drift_offset_counts``,
feedback/health_drift.py): the largest and the last of each film's.
"""

from __future__ import annotations

import numpy as np

from devices.types import FILM_NAMES
from feedback.health import TaxelFault, film_names

MIN_DRIFT_SPAN_S = 10.0  # a film's offset trend needs this long between its first and last tracked offset
# the tracked offset settles (release tails into their constant share) over about 20 s of grasps: the trend
# is read from then on
SETTLE_S = 20.0


class HealthLog:
    """Each taxel's health over a stream of maps: what ``palpate analyze --json`` reports per taxel."""

    def __init__(self, rows: int, cols: int, films: int) -> None:
        self.films = films
        self.maps = 0
        self._masked = np.zeros((rows, cols), np.int64)
        self._first = np.full((rows, cols), np.nan)
        self._last = np.full((rows, cols), np.nan)
        self._seen = np.zeros((len(TaxelFault), rows, cols), bool)  # every fault each taxel showed
        self._film_bits = np.zeros((rows, cols), np.int8)
        self._state = np.zeros((rows, cols), np.int8)
        # each film's first tracked offset, its first settled one and its newest, and when (a film under a
        # grasp all along has none)
        self._tf = np.full((films, rows, cols), np.nan)
        self._t0 = np.full((films, rows, cols), np.nan)
        self._o0 = np.full((films, rows, cols), np.nan)
        self._t1 = np.full((films, rows, cols), np.nan)
        self._o1 = np.full((films, rows, cols), np.nan)
        # the drift compensation's offset applied: the largest in size (signed), the last, when first nonzero
        self._comp_max = np.zeros((films, rows, cols))
        self._comp_last = np.zeros((films, rows, cols))
        self._comp_first = np.full((films, rows, cols), np.nan)

    def add(self, m) -> None:
        if m.sensor_fault is None:
            return
        self.maps += 1
        fault = np.asarray(m.sensor_fault)
        at = fault != 0
        self._masked += at
        self._first = np.where(at & np.isnan(self._first), m.t_s, self._first)
        self._last = np.where(at, m.t_s, self._last)
        self._seen[fault, np.arange(fault.shape[0])[:, None], np.arange(fault.shape[1])] = True
        self._film_bits |= np.asarray(m.sensor_fault_films)
        self._state = fault
        if m.offset_counts is not None:
            off = np.asarray(m.offset_counts)
            have = np.isfinite(off)
            self._tf = np.where(have & np.isnan(self._tf), m.t_s, self._tf)
            new = have & np.isnan(self._t0) & (m.t_s - self._tf >= SETTLE_S)
            if new.any():
                self._t0 = np.where(new, m.t_s, self._t0)
                self._o0 = np.where(new, off, self._o0)
            self._t1 = np.where(have, m.t_s, self._t1)
            self._o1 = np.where(have, off, self._o1)
        comp = m.drift_offset_counts
        if comp is not None and (comp.any() or self._comp_last.any()):
            comp = np.asarray(comp)
            self._comp_max = np.where(np.abs(comp) > np.abs(self._comp_max), comp, self._comp_max)
            self._comp_first = np.where((comp != 0) & np.isnan(self._comp_first), m.t_s, self._comp_first)
            self._comp_last = comp.copy()

    def drift_counts_per_s(self) -> np.ndarray:
        """Each film's offset trend against its neighbours' ``(films, rows, cols)``, counts per second from
        ``SETTLE_S`` after its offset was first tracked to the end; NaN where that spans less than
        ``MIN_DRIFT_SPAN_S``."""
        span = self._t1 - self._t0
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(span >= MIN_DRIFT_SPAN_S, (self._o1 - self._o0) / span, np.nan)

    def drift_by_film(self) -> dict[str, dict | None]:
        """Per film (by name): the largest drift rate in counts per minute, its taxel, and the median
        over the tracked taxels; None for a film no taxel of which was tracked long enough."""
        rate = self.drift_counts_per_s() * 60.0
        out: dict[str, dict | None] = {}
        for i, name in enumerate(FILM_NAMES[self.films]):
            r = rate[i]
            if not np.isfinite(r).any():
                out[name] = None
                continue
            at = np.unravel_index(int(np.nanargmax(np.abs(r))), r.shape)
            out[name] = {"max_counts_per_min": round(float(r[at]), 2), "taxel": f"r{at[0]}c{at[1]}",
                         "median_counts_per_min": round(float(np.nanmedian(np.abs(r))), 2),
                         "taxels": int(np.isfinite(r).sum())}
        return out

    def drift_compensation(self, r: int, c: int) -> dict:
        """A taxel's drift offsets applied over the stream, per film (by name): the largest in size (signed,
        counts), the last, and when the first was (None if it never was)."""
        return {name: {"largest_counts": round(float(self._comp_max[i, r, c]), 1),
                       "last_counts": round(float(self._comp_last[i, r, c]), 1),
                       "first_s": None if np.isnan(self._comp_first[i, r, c])
                       else round(float(self._comp_first[i, r, c]), 3)}
                for i, name in enumerate(FILM_NAMES[self.films])}

    def taxel(self, r: int, c: int) -> dict:
        kinds = [TaxelFault(i).text for i in range(1, len(TaxelFault)) if self._seen[i, r, c]]
        return {"state": TaxelFault(int(self._state[r, c])).text, "faults": kinds,
                "films": film_names(int(self._film_bits[r, c]), self.films),
                "masked_fraction": float(self._masked[r, c]) / self.maps if self.maps else 0.0,
                "first_fault_s": None if np.isnan(self._first[r, c]) else round(float(self._first[r, c]), 3),
                "last_fault_s": None if np.isnan(self._last[r, c]) else round(float(self._last[r, c]), 3),
                "drift_offset_counts": self.drift_compensation(r, c)}

    def masked_most(self) -> np.ndarray:
        """Taxels masked in most of the maps."""
        return 2 * self._masked > max(self.maps, 1)

    def summary(self) -> dict:
        drift = np.abs(self.drift_counts_per_s())
        at_fault = [{"name": f"r{r}c{c}", "row": r, "col": c, **self.taxel(r, c)}
                    for r, c in np.argwhere(self._masked > 0).tolist()]
        compensated = [{"name": f"r{r}c{c}", "row": r, "col": c, "films": self.drift_compensation(r, c)}
                       for r, c in np.argwhere((self._comp_max != 0).any(axis=0)).tolist()]
        return {"maps": self.maps, "taxels_at_fault": at_fault, "drift_compensated": compensated,
                "masked_now": int(np.count_nonzero(self._state)),
                "max_drift_counts_per_s": round(float(np.nanmax(drift)), 3) if np.isfinite(drift).any() else None,
                "drift_by_film": self.drift_by_film()}
