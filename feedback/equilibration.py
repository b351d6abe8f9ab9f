"""Per-taxel equilibration: each film's gain relative to the array's, from a uniform load.

A lab presses a uniform sheet on the whole face (as Tekscan equilibrates its
arrays): every taxel then carries the same load and the same rigid share, so any
difference between taxels' film signals is the films' own sensitivity. The gain
of a taxel's total film is its dynamic amplitude over the array's median; the
rigid film's is its rigid amplitude (ratio x amplitude) over the median. The
pipeline divides each film's force by its gain (``equilibrated``), stored with
the calibration (docs/model.md, "Equilibration").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError


@dataclass(frozen=True, eq=False)
class Equilibration:
    """Film gains ``(rows, cols)`` (1 = the device file's sensitivity) and their standard error."""

    rigid_gain: np.ndarray
    total_gain: np.ndarray
    gain_sd: float  # standard error of one gain (relative), from the spread over windows
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("rigid_gain", "total_gain"):
            g = np.array(getattr(self, name), dtype=float)
            if g.ndim != 2 or not (np.isfinite(g).all() and (g > 0).all()):
                raise InvalidValueError(f"equilibration {name} must be a 2-D array of positive gains")
            g.flags.writeable = False
            object.__setattr__(self, name, g)
        if self.rigid_gain.shape != self.total_gain.shape:
            raise InvalidValueError("equilibration rigid_gain and total_gain differ in shape")

    @property
    def shape(self) -> tuple[int, int]:
        return self.rigid_gain.shape

    @classmethod
    def from_windows(cls, force_ratio: np.ndarray, amplitude_n: np.ndarray, source: str = "") -> Equilibration:
        """Gains from ``(k, rows, cols)`` window ratios and amplitudes of a uniform load (NaN: no reading)."""
        ratio = np.asarray(force_ratio, dtype=float)
        amp = np.asarray(amplitude_n, dtype=float)
        rigid = ratio * amp
        with np.errstate(invalid="ignore", divide="ignore"):
            total_rel = amp / np.nanmedian(amp.reshape(amp.shape[0], -1), axis=1)[:, None, None]
            rigid_rel = rigid / np.nanmedian(rigid.reshape(rigid.shape[0], -1), axis=1)[:, None, None]
        valid = np.isfinite(total_rel) & np.isfinite(rigid_rel)
        counts = valid.sum(axis=0)
        if (counts < 2).any():
            raise InvalidValueError("the uniform-load recording has taxels with fewer than 2 readings: "
                                    "cannot equilibrate them")
        total_gain = np.nanmean(np.where(valid, total_rel, np.nan), axis=0)
        rigid_gain = np.nanmean(np.where(valid, rigid_rel, np.nan), axis=0)
        spread = np.nanstd(np.where(valid, rigid_rel / rigid_gain, np.nan), axis=0) / np.sqrt(counts)
        return cls(rigid_gain, total_gain, float(np.nanmedian(spread)), source)

    def equilibrated(self, device):
        """The device file with each taxel's sensitivities times its gains (same shape required)."""
        if self.shape != (device.rows, device.cols):
            raise InvalidValueError(
                f"the calibration's equilibration is {self.shape[0]}x{self.shape[1]}, "
                f"the device {device.rows}x{device.cols}")
        return dataclasses.replace(device, rigid_mv_per_n=device.rigid_mv_per_n * self.rigid_gain,
                                   total_mv_per_n=device.total_mv_per_n * self.total_gain)
