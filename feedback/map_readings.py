"""The map stage's readings: closed hops to per-taxel moduli, held readings and why a taxel has none.

For the hops a block closes (``feedback.force_window.ClosedHops``), all at once:

1. the thickness each hop inverts with (``feedback.thickness``), and each gated
   window's ratio read as a modulus with its interval (``feedback.reading``);
2. **held readings**: PVDF sees only changes of force, so a static grasp stops
   giving readings once the amplifier has forgotten the squeeze, although the
   tissue under the jaw has not changed. While a taxel stays in contact and no
   new window passes the gate, it keeps its last reading, marked ``held`` with
   its age (s since that window); losing contact (or an invalid sample) ends it.
   Vectorised over the hops: a held reading is the last fresh one since the
   taxel's last hop out of contact;
3. **apparent readings**: a taxel whose 3 x 3 neighbourhood reads moduli more than
   ``APPARENT_CONTRAST`` apart sits at a contrast edge, and if its own reading lies
   between the neighbourhood's extremes (by ``MIXED_MARGIN`` on either side) its
   footprint spans both sides: its reading is a mixture of what lies under it. It
   is flagged ``apparent`` and its interval widened to the neighbourhood's readings,
   which then hold what lies at its centre (the stiffest and softest taxels of an
   edge, which read what they sit on, keep theirs);
4. **why no reading**: a taxel with no reading (fresh or held) that the tissue
   loads (in contact, or a quasi-static force of at least ``light_contact_n``
   with a dynamic amplitude of at least ``light_amplitude_n``: far above the
   films' noise, below what the gate can read) is ``Flag.LIGHT_LOAD``, "in
   contact, too little load to read"; a taxel the tissue does not load, or any
   taxel while the window is still filling (a new stream, after a gap), stays
   ``Flag.NO_READING``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from feedback.adaptive_window import running_max
from feedback.force_window import ClosedHops
from feedback.model import ToothTable
from feedback.reading import read_modulus
from feedback.thickness import Thickness, ThicknessTracker
from feedback.types import Flag

_OK, _NO_READING, _LIGHT_LOAD = int(Flag.OK), int(Flag.NO_READING), int(Flag.LIGHT_LOAD)  # plain ints compare faster

APPARENT_CONTRAST = 1.5  # neighbours this far apart (max/min modulus): a contrast edge near the taxel
MIXED_MARGIN = 1.15  # and its reading this far inside both extremes: a mixture of the two sides
_KEPT = ("ratio", "ratio_se", "modulus", "lo", "hi", "tooth", "flag", "extrapolated", "t_s")
_RATIO, _SE, _MOD, _LO, _HI, _TOOTH, _FLAG, _EXTRA, _T = range(len(_KEPT))  # rows of the stacked readings


@dataclass(eq=False)
class HopReadings:
    """Per-taxel readings of k hops, arrays ``(k, rows, cols)``, and each hop's thickness."""

    ratio: np.ndarray
    ratio_se: np.ndarray
    modulus: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    tooth: np.ndarray
    flag: np.ndarray
    extrapolated: np.ndarray
    held: np.ndarray
    held_age_s: np.ndarray
    thickness: list[Thickness]
    apparent: np.ndarray


class ReadingStage:
    """Thickness, inversion, held readings and no-reading reasons, carried from block to block."""

    def __init__(self, curve, tooth: ToothTable, thickness: ThicknessTracker, settings, shape) -> None:
        self.curve, self.tooth, self.thickness, self.settings = curve, tooth, thickness, settings
        self.shape = shape
        self.reset()

    def reset(self) -> None:
        self.thickness.reset()
        self._has = np.zeros(self.shape, dtype=bool)  # a fresh reading since contact began
        self._last = np.full((len(_KEPT), *self.shape), np.nan)  # the last fresh reading, one row per _KEPT

    def end_held(self) -> None:
        """The link was down: whether the jaw stayed in contact is unknown, so no reading is held over it."""
        self._has[:] = False
        self._last[:] = np.nan

    def read(self, hops: ClosedHops) -> HopReadings:
        st = self.settings
        k = len(hops.times_s)
        gate = hops.gate
        # every reading kept, stacked: one row per name in _KEPT, (len(_KEPT), 1 + k, rows, cols), the
        # last fresh reading before this block first
        both = np.empty((len(_KEPT), k + 1, *self.shape))
        both[:, 0] = self._last
        fresh = both[:, 1:]
        fresh[:_FLAG] = np.nan
        fresh[_FLAG] = float(Flag.NO_READING)
        fresh[_EXTRA] = 0.0
        fresh[_T] = hops.times_s[:, 0, None, None]
        thickness = self.thickness.update(hops.jaw_force_n, hops.jaw_gap_mm)
        if gate.any():
            r, e = hops.slope[gate], hops.se[gate]
            pairs = [(t.mm, t.sd_mm) for t in thickness]
            one = pairs[0]
            if all(p[0] == one[0] and p[1] == one[1] for p in pairs):  # one thickness for the whole block:
                mm, sd = np.float64(one[0]), np.float64(one[1])  # a number, not one per reading
            else:
                per_hop = np.array(pairs)
                hop_of = np.nonzero(gate)[0]
                mm, sd = per_hop[hop_of, 0], per_hop[hop_of, 1]
            est = read_modulus(self.curve, r, e, coverage=st.interval_coverage, thickness_mm=mm,
                               thickness_sd_mm=sd)
            for i, value in enumerate((r, e, est.modulus_kpa, est.lo_kpa, est.hi_kpa, self.tooth(r), est.flag,
                                       est.extrapolated)):
                fresh[i][gate] = value
        out, held, age = self._hold(both, gate, hops.contact & ~hops.invalid)
        flag = out[_FLAG].astype(np.int8)
        apparent = _widen_at_edges(out[_MOD], out[_LO], out[_HI], flag == _OK)
        loaded = hops.contact | ((hops.forces[:, 1] >= st.light_contact_n) & (hops.amplitude_n >= st.light_amplitude_n))
        loaded &= hops.window_full  # a window still filling says nothing about the load
        flag[(flag == _NO_READING) & loaded & ~hops.invalid] = _LIGHT_LOAD
        return HopReadings(out[_RATIO], out[_SE], out[_MOD], out[_LO], out[_HI], out[_TOOTH],
                           flag, out[_EXTRA].astype(bool), held, age, thickness, apparent)

    def _hold(self, both: np.ndarray, gate: np.ndarray, touching: np.ndarray):
        """Fresh readings, and the last fresh one of the contact run where a hop has none.

        ``both``: the stacked readings ``(len(_KEPT), 1 + k, ...)``, the last fresh one first.
        """
        k = gate.shape[0]
        taxels = gate[0].size
        have = gate & touching
        waiting = touching & ~gate  # in contact without a fresh reading: held, if one was kept
        if not waiting.any():  # nothing to hold: the newest kept reading is the last fresh one
            held = np.zeros(gate.shape, dtype=bool)
            out = both[:, 1:]
            since = _last_row(~touching)  # the last hop out of contact, as a row of ``both`` (0: none)
            last = _last_row(have)  # the last fresh reading, as a row of ``both`` (0: none)
            kept_now = (last > since) | ((last == 0) & (since == 0) & self._has)
            end = last.reshape(-1).astype(np.intp) * taxels + np.arange(taxels)
        else:
            row = np.arange(k + 1).reshape(-1, *([1] * len(self.shape)))
            have = np.concatenate([self._has[None], have])
            touch = np.concatenate([self._has[None], touching])
            since = running_max(np.where(~touch, row, -1))  # the last hop out of contact
            last = running_max(np.where(have, row, -1))  # the last fresh reading
            kept = (last > since) & (last >= 0)
            held_all = kept & ~have & touch
            held_all[0] = False
            held = held_all[1:]
            flat = both.reshape(len(_KEPT), -1)
            # the reading each taxel shows: its own where fresh (or none), the kept one where held
            where = np.flatnonzero(held_all)
            out = flat.copy()
            if where.size:
                src = last.reshape(-1)[where] * taxels + where % taxels
                out[:, where] = flat[:, src]
            out = out.reshape(both.shape)[:, 1:]
            kept_now = kept[-1]
            end = np.maximum(last[-1], 0).reshape(-1) * taxels + np.arange(taxels)  # the newest kept reading
        newest = np.take(both.reshape(len(_KEPT), -1), end, axis=1)  # (a gather: [:, end], faster)
        self._last = np.where(kept_now, newest.reshape(len(_KEPT), *self.shape), np.nan)
        self._has = kept_now
        age = np.where(held, both[_T, 1:] - out[_T], np.nan)
        return out, held, age


def _widen_at_edges(modulus: np.ndarray, lo: np.ndarray, hi: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Flag readings at a contrast edge (``(k, rows, cols)``) and widen their intervals in place to the
    3 x 3 neighbourhood's readings; returns the flags."""
    if not ok.any():
        return np.zeros(ok.shape, dtype=bool)
    m = np.where(ok, modulus, np.nan)
    padded = np.pad(m, ((0, 0), (1, 1), (1, 1)), constant_values=np.nan)
    rows, cols = m.shape[1:]
    stack = np.stack([padded[:, i:i + rows, j:j + cols] for i in range(3) for j in range(3)])
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a neighbourhood with no reading: NaN, not flagged
        low, high = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
        apparent = (ok & (high > APPARENT_CONTRAST * low) & (m > MIXED_MARGIN * low)
                    & (MIXED_MARGIN * m < high))
    if apparent.any():
        np.copyto(lo, np.minimum(lo, low), where=apparent)
        np.copyto(hi, np.maximum(hi, high), where=apparent)
    return apparent


def _last_row(mask: np.ndarray) -> np.ndarray:
    """Per element of ``mask[0]``: 1 + the last index i with ``mask[i]`` (0: none).

    A maximum over rows numbered from 1 (a reduction over the first axis is fast;
    an argmax or a running maximum along it walks each column with a stride).
    """
    k = mask.shape[0]
    if k == 1:  # a live block's one hop: the same numbers, one numpy call
        return mask[0].astype(np.int16)
    rows = np.arange(1, k + 1, dtype=np.int16 if k < 32767 else np.int64).reshape(-1, *([1] * (mask.ndim - 1)))
    return (mask * rows).max(axis=0) if k else np.zeros(mask.shape[1:], dtype=rows.dtype)
