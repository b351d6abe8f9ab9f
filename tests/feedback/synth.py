"""Synthetic PVDF array signals for pipeline tests, built forward from known moduli.

True ratio (from a curve) -> rigid and total force per taxel -> the charge
amplifier's high-pass -> film volts through the device's sensitivities ->
ADC counts (rounded, optional white noise in counts, clipped to int16).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.types import FrameBlock
from feedback.conditioning import FilmForward
from feedback.device_config import DeviceConfig
from feedback.model import rigid_force_ratio
from feedback.reading import CurveUncertainty
from feedback.thickness_law import ThicknessLaw
from feedback.types import NO_CLASS, Flag


def vibration_force_n(n: int, rate_hz: float, preload_n: float, amplitude_n: float,
                      freq_hz: float = 10.0, ramp_s: float = 0.3) -> np.ndarray:
    """The paper's test: a preload pressed in over ``ramp_s`` then a sinusoidal vibration on top."""
    t = np.arange(n) / rate_hz
    ramp = np.clip(t / ramp_s, 0.0, 1.0)
    ramp = 0.5 - 0.5 * np.cos(np.pi * ramp)
    vib = np.where(t > ramp_s, amplitude_n * np.sin(2 * np.pi * freq_hz * (t - ramp_s)), 0.0)
    return preload_n * ramp + vib


def squeeze_force_n(n: int, rate_hz: float, peak_n: float, period_s: float = 1.2,
                    base_n: float = 0.0, start_s: float = 0.0) -> np.ndarray:
    """A grasp's own squeeze and release, repeated: raised-cosine cycles from base to peak."""
    t = np.arange(n) / rate_hz - start_s
    ramp = np.clip(t / 0.3, 0.0, 1.0)
    cycle = 0.5 - 0.5 * np.cos(2 * np.pi * np.clip(t, 0.0, None) / period_s)
    return base_n * (0.5 - 0.5 * np.cos(np.pi * ramp)) + (peak_n - base_n) * cycle * (t >= 0)


def film_counts(device: DeviceConfig, ratio: np.ndarray, total_force_n: np.ndarray,
                noise_counts: float = 0.0, seed: int = 0, offset_counts: float = 0.0) -> np.ndarray:
    """Counts ``(n, rows, cols, 2)`` for per-taxel ``ratio`` and total forces ``(n, rows, cols)``."""
    total = np.asarray(total_force_n, dtype=np.float64)
    if total.ndim == 1:
        total = np.broadcast_to(total[:, None, None], (total.shape[0], device.rows, device.cols))
    forces = np.stack([np.asarray(ratio) * total, total], axis=-1)
    noise = 0.0
    if noise_counts:
        noise = np.random.default_rng(seed).normal(0.0, noise_counts, forces.shape)
    return FilmForward(device).counts(forces, noise, offset_counts)


def as_block(device: DeviceConfig, counts: np.ndarray, first_frame: int = 0) -> FrameBlock:
    n = counts.shape[0]
    seq = np.arange(first_frame, first_frame + n, dtype=np.uint32)
    t_us = (np.arange(first_frame, first_frame + n) * (1e6 / device.sample_rate_hz)).astype(np.uint64)
    return FrameBlock(device.info, counts, seq, t_us, t_us * 1e-6)


@dataclass(frozen=True)
class Estimate:
    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray


class ModelCurve:
    """Contract double of CalibratedCurve: the rigid-indenter model with lam = E / E_c.

    E_c = 24 kPa (the paper's compliant cylinder, Table 1), equal thicknesses,
    A = 11.6; measurable range 1..1000 kPa; interval from ratio +- 1.96 se.
    """

    compliant_kpa = 24.0
    area_ratio = 11.6
    flexibility = 0.0  # a rigid indenter
    range_kpa = (1.0, 1000.0)
    modulus_range_kpa = range_kpa
    uncertainty = CurveUncertainty()  # knows no error of its own
    equilibration = None
    contrast_pattern = None
    thickness_law = ThicknessLaw("none", 3.0, 1e-3)  # reads the same at any thickness

    @property
    def ratio_range(self):
        return tuple(float(self.force_ratio(e)) for e in self.range_kpa)

    def with_equilibration(self, equilibration):
        raise NotImplementedError("a test double has no films to equilibrate")

    def force_ratio(self, modulus_kpa):
        return rigid_force_ratio(np.asarray(modulus_kpa, dtype=float) / self.compliant_kpa,
                                 self.area_ratio)

    def _modulus(self, r):
        a = self.area_ratio
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.compliant_kpa * (r * (1 + a) - 1) / (1 - r)

    def invert(self, ratio, ratio_se=None):
        r = np.asarray(ratio, dtype=float)
        se = np.zeros_like(r) if ratio_se is None else np.asarray(ratio_se, dtype=float)
        lo_r, hi_r = self.force_ratio(self.range_kpa[0]), self.force_ratio(self.range_kpa[1])
        flag = np.full(r.shape, int(Flag.OK), dtype=np.int8)
        flag[r < lo_r] = Flag.SOFTER_THAN_MEASURABLE
        flag[r > hi_r] = Flag.STIFFER_THAN_MEASURABLE
        flag[~np.isfinite(r)] = Flag.NO_READING
        ok = flag == Flag.OK
        m = np.where(ok, self._modulus(np.clip(r, lo_r, hi_r)), np.nan)
        lo = np.where(ok, self._modulus(np.clip(r - 1.96 * se, lo_r, hi_r)), np.nan)
        hi = np.where(ok, self._modulus(np.clip(r + 1.96 * se, lo_r, hi_r)), np.nan)
        return Estimate(m, lo, hi, flag)


class ThresholdClasses:
    """Contract double of SoftnessClasses: fixed kPa edges with a relative hysteresis band."""

    names = ("very soft", "soft", "firm", "hard")
    edges_kpa = (20.0, 60.0, 200.0)
    band = 0.1

    @property
    def hardest(self) -> int:
        return len(self.names) - 1

    def classify(self, modulus_kpa, flag, previous=None):
        m = np.asarray(modulus_kpa, dtype=float)
        ok = (np.asarray(flag) == Flag.OK) & np.isfinite(m)
        k = np.searchsorted(self.edges_kpa, np.where(ok, m, 0.0)).astype(np.int8)
        if previous is not None:
            prev = np.asarray(previous)
            edges = np.array(self.edges_kpa)
            for i in range(len(self.names)):
                lo = edges[i - 1] * (1 - self.band) if i > 0 else -np.inf
                hi = edges[i] * (1 + self.band) if i < len(edges) else np.inf
                keep = ok & (prev == i) & (m >= lo) & (m < hi)
                k[keep] = i
        return np.where(ok, k, NO_CLASS).astype(np.int8)

    def classify_hops(self, modulus_kpa, flag, previous=None):
        out = np.empty(np.shape(modulus_kpa), dtype=np.int8)
        for i in range(out.shape[0]):
            out[i] = previous = self.classify(modulus_kpa[i], flag[i], previous=previous)
        return out


def noise_sweep(noise_counts=(0.0, 1.0, 3.0, 10.0, 30.0), moduli_kpa=(10.0, 30.0, 100.0, 300.0),
                seconds: float = 3.0, seed: int = 7):
    """Modulus error against ADC noise on both films, 10 Hz vibration (0.2 N preload, 0.05 N).

    Returns rows ``(noise_counts, modulus_kpa, median |error| %, p90 |error| %,
    share of taxel-hops with a fresh reading, not a held one)`` from 1 s on (after the press and one window).
    """
    from feedback.calibration import load_calibration
    from feedback.device_config import load_device_config
    from feedback.pipeline import Pipeline

    dev = load_device_config()
    curve = load_calibration()
    n = int(seconds * dev.sample_rate_hz)
    total = vibration_force_n(n, dev.sample_rate_hz, 0.2, 0.05)
    out = []
    for sigma in noise_counts:
        for e in moduli_kpa:
            ratio = curve.force_ratio(np.full((dev.rows, dev.cols), e))
            counts = film_counts(dev, ratio, total, noise_counts=sigma, seed=seed)
            maps = Pipeline(dev, curve).process(counts)
            tail = [m for m in maps if m.t_s >= 1.0]  # after the press and one window
            # fresh readings only: a held one repeats the last window that passed the gate
            est = np.stack([np.where(m.held, np.nan, m.modulus_kpa) for m in tail])
            err = np.abs(est[np.isfinite(est)] / e - 1.0) * 100.0
            share = float(np.isfinite(est).mean())
            med = float(np.median(err)) if err.size else float("nan")
            p90 = float(np.percentile(err, 90)) if err.size else float("nan")
            out.append((sigma, e, med, p90, share))
    return out


if __name__ == "__main__":  # python -m tests.feedback.synth: the table in docs/pipeline.md
    print("| noise (counts RMS) | modulus (kPa) | median abs error | p90 abs error | readings |")
    print("|---:|---:|---:|---:|---:|")
    for sigma, e, med, p90, share in noise_sweep():
        print(f"| {sigma:g} | {e:g} | {med:.2f} % | {p90:.2f} % | {share:.0%} |")
