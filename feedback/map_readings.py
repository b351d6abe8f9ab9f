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
3. **why no reading**: a taxel with no reading (fresh or held) that the tissue
   loads (in contact, or a quasi-static force of at least ``light_contact_n``
   with a dynamic amplitude of at least ``light_amplitude_n``: far above the
   films' noise, below what the gate can read) is ``Flag.LIGHT_LOAD``, "in
   contact, too little load to read"; a taxel the tissue does not load, or any
   taxel while the window is still filling (a new stream, after a gap), stays
   ``Flag.NO_READING``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feedback.force_window import ClosedHops
from feedback.model import ToothTable
from feedback.reading import read_modulus
from feedback.thickness import Thickness, ThicknessTracker
from feedback.types import Flag

_KEPT = ("ratio", "ratio_se", "modulus", "lo", "hi", "tooth", "flag", "extrapolated", "t_s")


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


class ReadingStage:
    """Thickness, inversion, held readings and no-reading reasons, carried from block to block."""

    def __init__(self, curve, tooth: ToothTable, thickness: ThicknessTracker, settings, shape) -> None:
        self.curve, self.tooth, self.thickness, self.settings = curve, tooth, thickness, settings
        self.shape = shape
        self.reset()

    def reset(self) -> None:
        self.thickness.reset()
        self._has = np.zeros(self.shape, dtype=bool)  # a fresh reading since contact began
        self._last = {name: np.full(self.shape, np.nan) for name in _KEPT}

    def end_held(self) -> None:
        """The link was down: whether the jaw stayed in contact is unknown, so no reading is held over it."""
        self._has[:] = False
        for value in self._last.values():
            value[:] = np.nan

    def read(self, hops: ClosedHops) -> HopReadings:
        st = self.settings
        k = len(hops.times_s)
        shape = (k, *self.shape)
        gate = hops.gate
        fresh = {name: np.full(shape, np.nan) for name in _KEPT}
        fresh["flag"] = np.full(shape, float(Flag.NO_READING))
        fresh["extrapolated"] = np.zeros(shape)
        fresh["t_s"] = np.broadcast_to(hops.times_s[:, 0, None, None], shape).copy()
        thickness = self.thickness.update(hops.jaw_force_n, hops.jaw_gap_mm)
        if gate.any():
            r, e = hops.slope[gate], hops.se[gate]
            per_hop = np.array([(t.mm, t.sd_mm) for t in thickness])
            est = read_modulus(self.curve, r, e, interval_z=st.interval_z,
                               thickness_mm=np.broadcast_to(per_hop[:, 0, None, None], shape)[gate],
                               thickness_sd_mm=np.broadcast_to(per_hop[:, 1, None, None], shape)[gate])
            for name, value in (("ratio", r), ("ratio_se", e), ("modulus", est.modulus_kpa), ("lo", est.lo_kpa),
                                ("hi", est.hi_kpa), ("tooth", self.tooth(r)), ("flag", est.flag),
                                ("extrapolated", est.extrapolated)):
                fresh[name][gate] = value
        out, held, age = self._hold(fresh, gate, hops.contact & ~hops.invalid)
        flag = out["flag"].astype(np.int8)
        loaded = hops.contact | ((hops.forces[:, 1] >= st.light_contact_n) & (hops.amplitude_n >= st.light_amplitude_n))
        loaded &= hops.window_full  # a window still filling says nothing about the load
        flag[(flag == Flag.NO_READING) & loaded & ~hops.invalid] = Flag.LIGHT_LOAD
        return HopReadings(out["ratio"], out["ratio_se"], out["modulus"], out["lo"], out["hi"], out["tooth"],
                           flag, out["extrapolated"].astype(bool), held, age, thickness)

    def _hold(self, fresh: dict, gate: np.ndarray, touching: np.ndarray):
        """Fresh readings, and the last fresh one of the contact run where a hop has none."""
        k = gate.shape[0]
        row = np.arange(k + 1).reshape(-1, *([1] * len(self.shape)))
        have = np.concatenate([self._has[None], gate & touching])
        touch = np.concatenate([self._has[None], touching])
        since = np.maximum.accumulate(np.where(~touch, row, -1), axis=0)  # the last hop out of contact
        last = np.maximum.accumulate(np.where(have, row, -1), axis=0)  # the last fresh reading
        kept = (last > since) & (last >= 0)
        held = (kept & ~have & touch)[1:]
        src = np.maximum(last, 0)
        out = {}
        for name in _KEPT:
            both = np.concatenate([self._last[name][None], fresh[name]])
            value = np.take_along_axis(both, src, axis=0)
            out[name] = np.where(np.concatenate([np.zeros_like(held[:1]), held]), value, both)[1:]
            self._last[name] = np.where(kept[-1], value[-1], np.nan)
        self._has = kept[-1]
        age = np.where(held, fresh["t_s"] - out["t_s"], np.nan)
        return out, held, age
