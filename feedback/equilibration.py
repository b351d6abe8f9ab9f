"""Per-taxel equilibration: each film's gain and time constant, from a uniform load on one device.

A lab presses a uniform sheet on the whole face and holds it (as Tekscan
equilibrates its arrays): every taxel then carries the same load and the same
rigid share, so any difference between taxels' film signals is the films' own.

- Gain: a taxel's total film's dynamic amplitude over the array's median, and
  its rigid film's (ratio x amplitude) over theirs, averaged over the windows.
- Time constant: while the load is held, a film's output decays with its
  amplifier's time constant; the means of its counts over consecutive stretches
  (whole periods of any vibration) fall as exp(-t/tau), so a straight-line fit of
  their logarithm gives tau (``film_time_constants``).

The films belong to one device, so an equilibration names the device it was
measured on (``device_id``, from the recording) and the pipeline applies it only
to frames from that device (``applies_to``); another array of the same model has
films of its own. The pipeline divides each film's force by its gain and inverts
each film's amplifier with its own time constant (``equilibrated``).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.types import DeviceInfo


@dataclass(frozen=True, eq=False)
class Equilibration:
    """Film gains ``(rows, cols)`` (1 = the device file's sensitivity), time constants, their errors."""

    rigid_gain: np.ndarray
    total_gain: np.ndarray
    gain_sd: float  # standard error of one gain (relative), from the spread over windows
    source: str = ""
    device_id: str = ""  # the device instance measured ("" : any device of this shape)
    rigid_tau_s: np.ndarray | None = None  # (rows, cols) each film's amplifier time constant, if measured
    total_tau_s: np.ndarray | None = None
    tau_sd: float = 0.0  # standard error of one time constant (relative)

    def __post_init__(self) -> None:
        for name in ("rigid_gain", "total_gain", "rigid_tau_s", "total_tau_s"):
            if getattr(self, name) is None:
                continue
            g = np.array(getattr(self, name), dtype=float)
            if g.ndim != 2 or not (np.isfinite(g).all() and (g > 0).all()):
                raise InvalidValueError(f"equilibration {name} must be a 2-D array of positive values")
            g.flags.writeable = False
            object.__setattr__(self, name, g)
        shapes = {getattr(self, n).shape for n in ("rigid_gain", "total_gain", "rigid_tau_s", "total_tau_s")
                  if getattr(self, n) is not None}
        if len(shapes) != 1:
            raise InvalidValueError("equilibration gains and time constants differ in shape")
        if (self.rigid_tau_s is None) != (self.total_tau_s is None):
            raise InvalidValueError("equilibration needs both films' time constants, or neither")

    @property
    def shape(self) -> tuple[int, int]:
        return self.rigid_gain.shape

    def applies_to(self, info: DeviceInfo) -> bool:
        """Whether these are this device's films: the same instance (device id) and shape."""
        return (info.rows, info.cols) == self.shape and (not self.device_id or info.device_id == self.device_id)

    def describe(self, info: DeviceInfo) -> str:
        """One line: applied to this device, or why not."""
        if self.applies_to(info):
            return f"equilibrated for {self.device_id or 'this shape'} ({self.source})"
        if (info.rows, info.cols) != self.shape:
            return (f"equilibration is {self.shape[0]}x{self.shape[1]}, the device {info.rows}x{info.cols}: "
                    "not equilibrated")
        return (f"equilibration measured on {self.device_id}, not on {info.device_id or 'this device'}: "
                "not equilibrated")

    @classmethod
    def from_windows(cls, force_ratio: np.ndarray, amplitude_n: np.ndarray, source: str = "",
                     device_id: str = "", hops_per_window: int = 1) -> Equilibration:
        """Gains from ``(k, rows, cols)`` window ratios and amplitudes of a uniform load (NaN: no reading).

        Windows that overlap (one every hop, ``hops_per_window`` hops long) are not
        independent: the gains' standard error counts one independent window per
        ``hops_per_window`` windows.
        """
        ratio = np.asarray(force_ratio, dtype=float)
        amp = np.asarray(amplitude_n, dtype=float)
        rigid = ratio * amp
        with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # windows without a reading (NaN) are expected
            total_rel = amp / np.nanmedian(amp.reshape(amp.shape[0], -1), axis=1)[:, None, None]
            rigid_rel = rigid / np.nanmedian(rigid.reshape(rigid.shape[0], -1), axis=1)[:, None, None]
        valid = np.isfinite(total_rel) & np.isfinite(rigid_rel)
        counts = valid.sum(axis=0)
        if (counts < 2).any():
            raise InvalidValueError("the uniform-load recording has taxels with fewer than 2 readings: "
                                    "cannot equilibrate them")
        total_gain = np.nanmean(np.where(valid, total_rel, np.nan), axis=0)
        rigid_gain = np.nanmean(np.where(valid, rigid_rel, np.nan), axis=0)
        independent = np.maximum(counts / max(int(hops_per_window), 1), 1.0)
        spread = np.nanstd(np.where(valid, rigid_rel / rigid_gain, np.nan), axis=0) / np.sqrt(independent)
        return cls(rigid_gain, total_gain, float(np.nanmedian(spread)), source, device_id)

    def with_time_constants(self, tau_s: np.ndarray, tau_sd: float) -> Equilibration:
        """The same gains with measured time constants ``(rows, cols, 2)`` (rigid, total)."""
        tau = np.asarray(tau_s, dtype=float)
        return dataclasses.replace(self, rigid_tau_s=tau[..., 0], total_tau_s=tau[..., 1], tau_sd=float(tau_sd))

    def equilibrated(self, device):
        """The device file with each taxel's sensitivities times its gains and its films' time constants."""
        if self.shape != (device.rows, device.cols):
            raise InvalidValueError(
                f"the calibration's equilibration is {self.shape[0]}x{self.shape[1]}, "
                f"the device {device.rows}x{device.cols}")
        tau = None if self.rigid_tau_s is None else np.stack([self.rigid_tau_s, self.total_tau_s], axis=-1)
        return dataclasses.replace(device, rigid_mv_per_n=device.rigid_mv_per_n * self.rigid_gain,
                                   total_mv_per_n=device.total_mv_per_n * self.total_gain, film_tau_s=tau)


def film_time_constants(means: np.ndarray, times_s: np.ndarray) -> tuple[np.ndarray, float]:
    """Each film's time constant from the means of its output ``(k, ...)`` over stretches of a held load.

    ``means`` decay as A exp(-t/tau) (times ``times_s``, ``(k,)``): a least-squares
    line through their logarithm per film gives -1/tau. Returns tau (the trailing
    shape) and the relative standard error of one tau (from the fit's residuals:
    the median over the films of each channel, the larger channel's, since the
    small rigid-film signal fits worse). Raises if fewer than 4 stretches, or a film whose output changes
    sign or does not decay.
    """
    m = np.asarray(means, dtype=float)
    t = np.asarray(times_s, dtype=float)
    if m.shape[0] < 4:
        raise InvalidValueError(f"a held load of {m.shape[0]} stretches: need at least 4 to fit time constants")
    sign = np.sign(m[0])
    if not (np.all(m * sign > 0) and np.all(sign != 0)):
        raise InvalidValueError("a film's output changes sign during the held load: no time constant to fit")
    y = np.log(m * sign)
    tc = t - t.mean()
    sxx = float(tc @ tc)
    slope = np.tensordot(tc, y - y.mean(axis=0), axes=(0, 0)) / sxx
    if not np.all(slope < 0):
        raise InvalidValueError("a film's output does not decay during the held load: no time constant to fit")
    resid = y - y.mean(axis=0) - slope * tc.reshape(-1, *([1] * (y.ndim - 1)))
    slope_se = np.sqrt((resid**2).sum(axis=0) / (t.size - 2) / sxx)
    tau = -1.0 / slope
    rel = np.atleast_1d(slope_se / -slope)
    return tau, float(np.median(rel.reshape(-1, rel.shape[-1]), axis=0).max())
