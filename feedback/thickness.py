"""The tissue's thickness for the inversion: the jaw gap when the jaw closed on it, or the device's nominal.

The model's lam = E T_c/(E_c T) takes the tissue's unloaded thickness. The jaw
gap falls as the grasp squeezes, so the thickness of the tissue in the jaw is the
gap when contact began. Contact is known per map, so the onset is resolved to a
block: the thickness is the largest gap of the last block before contact, of the
block in which it began and of every block since (the jaw only closes during a
grasp). A jaw that closes from wide open within one block overestimates it (a
limit: the gap at the first frame above the contact force would be exact). Out
of contact it follows the gap. Without any gap (a device
that sends no JAW packets) it is the device file's nominal thickness with its
stated uncertainty, and the map says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GAP_SD_MM = 0.05  # a jaw encoder's standard uncertainty (50 um): the measured thickness's


@dataclass(frozen=True)
class Thickness:
    """What the pipeline inverts with: thickness (mm), its standard uncertainty, and whether measured."""

    mm: float
    sd_mm: float
    measured: bool
    gap_mm: float = math.nan  # the newest jaw gap (NaN: none)

    def describe(self) -> str:
        how = "measured" if self.measured else "assumed"
        return f"thickness {how} {self.mm:.1f} +- {self.sd_mm:.1f} mm"


class ThicknessTracker:
    """Follows the jaw gap through contact; ``current`` is what the next maps invert with."""

    def __init__(self, nominal_mm: float, nominal_sd_mm: float) -> None:
        self.nominal = Thickness(float(nominal_mm), float(nominal_sd_mm), False)
        self.reset()

    def reset(self) -> None:
        self._gap = math.nan
        self._open = math.nan  # the last block's largest gap while out of contact
        self._at_contact = math.nan
        self.current = self.nominal

    def update(self, gaps_mm: np.ndarray | None, in_contact: bool) -> Thickness:
        """Take a block's per-frame gaps (NaN: none yet) and whether the jaw is on tissue."""
        if gaps_mm is not None and len(gaps_mm):
            finite = np.asarray(gaps_mm, dtype=float)
            finite = finite[np.isfinite(finite) & (finite > 0)]
            if finite.size:
                self._gap = float(finite[-1])
                top = float(finite.max())
                if in_contact:
                    start = self._at_contact if not math.isnan(self._at_contact) else self._open
                    self._at_contact = top if math.isnan(start) else max(start, top)
                else:  # out of contact (as of the last map): this block may hold the onset
                    self._at_contact = top if math.isnan(self._open) else max(self._open, top)
                    self._open = top
        if math.isnan(self._gap):
            self.current = self.nominal
        else:
            t = self._gap if math.isnan(self._at_contact) else self._at_contact
            self.current = Thickness(t, GAP_SD_MM, True, self._gap)
        return self.current
