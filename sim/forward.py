"""The forward model: what a grasper jaw of PVDF taxels would deliver on a phantom.

Chain, per frame (vectorised over frames and taxels):

1. Grasp profile -> jaw force F(t) (close, squeeze to a target, hold with an
   optional 10 Hz vibration as in the paper's set-up, release; or a continuous
   hold-and-vibrate for streaming).
2. Jaw -> taxels. The jaw is rows x cols taxels at the device pitch, centred on
   the grasp position; taxel (r, c) sits at
   ``x + (r - (rows-1)/2)*pitch, y + (c - (cols-1)/2)*pitch``. Each taxel's
   modulus is the mean over its footprint (``supersample`` x ``supersample``
   points); the share of its footprint on the tissue is its coverage. A rigid jaw
   squeezes like a rigid indenter: every contacted taxel is pressed by the same
   displacement, so its force is proportional to its stiffness. A taxel of the
   paper's sensor over tissue of modulus E has rigid-part stiffness
   ``A_r*E/T`` and total stiffness ``A_r*E/(T*FR(E))`` (FR the force ratio), so
   the load shares as ``coverage*E/FR(E)``. Off-tissue taxels get no load.
3. Each taxel's rigid/total split is the calibrated curve's ``force_ratio`` at
   the local (effective) modulus.
4. Films and charge amplifier: volts = sensitivity * high-pass(force), the
   first-order recursion of ``feedback.conditioning.HighPass`` with the device
   file's time constant (the one the pipeline inverts); then Gaussian noise in
   counts (float32), ADC quantisation to int16 with saturation. Without pulsing
   vessels or strain stiffening the per-taxel load per newton of jaw force is
   fixed, so the jaw force is filtered once and scaled per taxel (exact, by
   linearity), which is what makes the simulator fast.

Optional effects the paper names as what its linear model misses (both off by
default): rubber non-linearity (strain stiffening, E_eff = E*(1 + beta*strain),
strain = jaw displacement / thickness, solved by fixed-point iteration) and
viscoelasticity (a standard linear solid with relaxation strength g and time
constant tau_v: the split is taken at its storage modulus at the profile's
vibration frequency, E' = E*(1 + g*(w*tau_v)**2/(1 + (w*tau_v)**2))).

Deterministic for a seed: frames depend only on the seed, the settings and the
frame index, not on how ``generate`` calls chop the stream.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from devices.errors import InvalidValueError
from devices.errors import positive as _positive
from devices.types import RIGID_CHANNEL, TOTAL_CHANNEL, DeviceInfo
from feedback.model import rigid_force_ratio
from sim.films import FilmModel
from sim.grasp import GraspProfile
from sim.phantoms import Phantom
from sim.taxel_field import taxel_field

INT16_MIN, INT16_MAX = -32768, 32767
MAX_STRAIN = 0.8  # the non-linear model's strain is capped here (tissue cannot be squeezed flat)


@dataclass(frozen=True)
class ModelCurve:
    """The 2D model's rigid-indenter force ratio at lam = s*E (uncalibrated; tests and fallback).

    The calibrated curve (``feedback.calibration``) is the default; this one is
    the same physics with stated parameters, for when a known closed form helps.
    """

    s_per_kpa: float = 0.05
    area_ratio: float = 11.6

    def force_ratio(self, modulus_kpa) -> np.ndarray:
        return rigid_force_ratio(self.s_per_kpa * np.asarray(modulus_kpa, dtype=float), self.area_ratio)


class TissueSimulator:
    """A ``FrameGenerator``: int16 counts of a jaw grasping a phantom (see the module doc).

    ``curve`` is anything with ``force_ratio(modulus_kpa)`` (default: the shipped
    calibration); ``films`` the PVDF/amplifier model (default: the shipped device
    file). ``set_position`` and ``set_profile`` may be called from any thread
    while another generates; they take effect at the next ``generate`` call.
    """

    def __init__(
        self,
        phantom: Phantom,
        info: DeviceInfo | None = None,
        *,
        curve=None,
        films: FilmModel | None = None,
        profile: GraspProfile | None = None,
        position_mm: tuple[float, float] | None = None,
        seed: int = 0,
        nonlinearity: float = 0.0,
        viscoelastic_gain: float = 0.0,
        viscoelastic_tau_s: float = 0.05,
        supersample: int = 3,
    ) -> None:
        from sim import defaults

        if info is None or films is None:
            dev_info, dev_films = defaults.device()
            info = info or dev_info
            films = films or dev_films
        if not isinstance(info, DeviceInfo):
            raise InvalidValueError(f"info must be a DeviceInfo, got {type(info).__name__}")
        self._info = info
        self._curve = curve if curve is not None else defaults.curve()
        self._films = films
        self._phantom = phantom
        if not (isinstance(supersample, int) and 1 <= supersample <= 16):
            raise InvalidValueError(f"supersample must be an integer in 1..16, got {supersample!r}")
        self._supersample = supersample
        self._nonlinearity = _positive("nonlinearity", nonlinearity, allow_zero=True)
        self._viscoelastic_gain = _positive("viscoelastic_gain", viscoelastic_gain, allow_zero=True)
        self._viscoelastic_tau_s = _positive("viscoelastic_tau_s", viscoelastic_tau_s)
        # Loads vary frame by frame only with a pulsing vessel or strain stiffening; otherwise
        # the per-taxel load per newton of jaw force is fixed for a position and profile.
        self._static = not phantom.pulsing and self._nonlinearity == 0
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._lock = threading.Lock()
        self._frame = 0
        self._profile = profile or GraspProfile()
        self._profile_start_frame = 0
        self._jaw_table: tuple[int, int, np.ndarray] | None = None  # (lead frames, period frames, forces)
        # The charge amplifier: the recursion of feedback.conditioning.HighPass
        # (a = tau/(tau + dt); tests check they agree), with its state per taxel and
        # channel kept here so the static path can filter the jaw force once and scale it.
        a = films.tau_s / (films.tau_s + 1.0 / info.sample_rate_hz)
        self._hp_b, self._hp_a = np.array([a, -a]), np.array([1.0, -a])
        self._hp_zi = np.zeros((1, *info.shape))
        self._volts_per_n = films.volts_per_newton((info.rows, info.cols))
        self._unit_cache: np.ndarray | None = None
        if position_mm is None:
            position_mm = (phantom.size_mm[0] / 2.0, phantom.size_mm[1] / 2.0)
        self._position = (0.0, 0.0)
        self._field = None
        self.set_position(*position_mm)

    # --- the FrameGenerator protocol ------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    def generate(self, n: int) -> np.ndarray:
        """The next ``n`` frames as int16 counts ``(n, rows, cols, 2)``."""
        if not (isinstance(n, int | np.integer) and n >= 0):
            raise InvalidValueError(f"n must be a non-negative integer, got {n!r}")
        n = int(n)
        shape = (n, *self._info.shape)
        with self._lock:
            volts = self._volts_locked(n)
            noise = self._rng.standard_normal(shape, dtype=np.float32)
        counts = volts * (1.0 / np.asarray(self._info.volts_per_count))
        counts += noise * np.asarray(self._films.noise_counts_rms, dtype=np.float32)
        np.rint(counts, out=counts)
        np.clip(counts, INT16_MIN, INT16_MAX, out=counts)
        return counts.astype(np.int16)

    @property
    def nonlinearity(self) -> float:
        return self._nonlinearity

    @property
    def viscoelastic_gain(self) -> float:
        return self._viscoelastic_gain

    @property
    def viscoelastic_tau_s(self) -> float:
        return self._viscoelastic_tau_s

    # --- controls ---------------------------------------------------------------------

    @property
    def phantom(self) -> Phantom:
        return self._phantom

    @property
    def curve(self):
        return self._curve

    @property
    def films(self) -> FilmModel:
        return self._films

    @property
    def seed(self) -> int:
        return self._seed

    @property
    def position_mm(self) -> tuple[float, float]:
        with self._lock:
            return self._position

    @property
    def profile(self) -> GraspProfile:
        with self._lock:
            return self._profile

    @property
    def time_s(self) -> float:
        """Simulated time of the next frame."""
        with self._lock:
            return self._frame / self._info.sample_rate_hz

    def set_position(self, x_mm: float, y_mm: float) -> None:
        """Move the jaw's centre to (x, y) in tissue coordinates (mm)."""
        x_mm, y_mm = float(x_mm), float(y_mm)
        if not (math.isfinite(x_mm) and math.isfinite(y_mm)):
            raise InvalidValueError(f"position must be finite, got ({x_mm!r}, {y_mm!r})")
        field = taxel_field(self._phantom, self._info, x_mm, y_mm, self._supersample)
        with self._lock:
            self._position = (x_mm, y_mm)
            self._field = field
            self._unit_cache = None

    def set_profile(self, profile: GraspProfile, restart: bool = True) -> None:
        """Use another grasp profile; with ``restart`` it begins at the next frame (a new grasp)."""
        with self._lock:
            self._profile = profile
            self._unit_cache = None
            self._jaw_table = None
            if restart:
                self._profile_start_frame = self._frame

    def restart_grasp(self) -> None:
        """Start the current profile again at the next frame (the trainee grasps again)."""
        with self._lock:
            self._profile_start_frame = self._frame

    def taxel_modulus_kpa(self, t_s: float = 0.0) -> np.ndarray:
        """The true per-taxel modulus the jaw touches now (NaN off tissue): the ground truth."""
        with self._lock:
            return self._modulus_locked(np.array([t_s]))[0]

    def contact(self) -> np.ndarray:
        """Which taxels touch tissue at the current position."""
        with self._lock:
            return self._field.coverage > 0

    # --- the model --------------------------------------------------------------------

    def _modulus_locked(self, t: np.ndarray) -> np.ndarray:
        field = self._field
        modulus = np.broadcast_to(field.modulus_kpa, (t.size, *field.modulus_kpa.shape))
        if field.pulses:
            modulus = modulus.copy()
            for weight, hz, kpa in field.pulses:
                wave = 0.5 * kpa * (1.0 + np.sin(2 * np.pi * hz * t))
                modulus += wave[:, None, None] * weight[None]
        return modulus

    def _effective_modulus(self, modulus: np.ndarray) -> np.ndarray:
        g = self._viscoelastic_gain
        if g == 0:
            return modulus
        omega = 2 * np.pi * (self._profile.vibration_hz if self._profile.vibration_n > 0
                             else 1.0 / (2 * self._profile.close_s))
        wt2 = (omega * self._viscoelastic_tau_s) ** 2
        return modulus * (1.0 + g * wt2 / (1.0 + wt2))

    def _volts_locked(self, n: int) -> np.ndarray:
        """Film voltages ``(n, rows, cols, 2)`` of the next n frames (advances the frame count)."""
        info = self._info
        frames = self._frame + np.arange(n)
        jaw_force = self._jaw_force_locked(frames - self._profile_start_frame)
        self._frame += n
        if n == 0:
            return np.zeros((0, *info.shape))
        if self._static:
            if self._unit_cache is None:
                self._unit_cache = self._unit_loads(self._modulus_locked(np.zeros(1)), jaw_force[:1])[0]
            unit = self._unit_cache  # (rows, cols, 2): N through each film per N of jaw force
            # Linear and time-invariant: HP(jaw * unit) = HP0(jaw) * unit + the free response
            # of the carried state, zi * a**k.
            hp_jaw = lfilter(self._hp_b, self._hp_a, jaw_force)
            decay = self._hp_a_pow(n)
            y = hp_jaw[:, None, None, None] * unit + decay[:, None, None, None] * self._hp_zi
            self._hp_zi = (self._hp_b[0] * (y[-1] - jaw_force[-1] * unit))[None]
        else:
            t = frames / info.sample_rate_hz
            forces = jaw_force[:, None, None, None] * self._unit_loads(self._modulus_locked(t), jaw_force)
            y, self._hp_zi = lfilter(self._hp_b, self._hp_a, forces, axis=0, zi=self._hp_zi)
        y *= self._volts_per_n
        return y

    def _jaw_force_locked(self, k: np.ndarray) -> np.ndarray:
        """Jaw force at profile frames k >= 0, from a table of one period when the period is whole frames.

        A repeating grasp repeats every ``period_s``; a continuous hold repeats every
        vibration period after closing. When that is a whole number of frames the
        force is looked up (what makes small blocks cheap); otherwise computed.
        """
        rate = self._info.sample_rate_hz
        if self._jaw_table is None:
            p = self._profile
            if p.continuous:
                lead = p.open_s + p.close_s
                period = 1.0 / p.vibration_hz if p.vibration_hz > 0 and p.vibration_n > 0 else 1.0
            else:
                lead, period = 0.0, p.period_s if p.repeat else math.inf
            lead_frames = lead * rate
            period_frames = period * rate
            whole = (math.isfinite(period_frames) and abs(period_frames - round(period_frames)) < 1e-9
                     and abs(lead_frames - round(lead_frames)) < 1e-9 and 1 <= period_frames <= 10**6)
            if whole:
                lead_n, period_n = int(round(lead_frames)), int(round(period_frames))
                table = p.force_n(np.arange(lead_n + period_n) / rate)
                self._jaw_table = (lead_n, period_n, table)
            else:
                self._jaw_table = (0, 0, np.empty(0))
        lead_n, period_n, table = self._jaw_table
        if period_n == 0:
            return self._profile.force_n(k / rate)
        index = np.where(k < lead_n, k, lead_n + (k - lead_n) % period_n)
        return table[index]

    def _hp_a_pow(self, n: int) -> np.ndarray:
        return (-self._hp_a[1]) ** np.arange(n, dtype=float)

    def _unit_loads(self, modulus: np.ndarray, jaw_force: np.ndarray) -> np.ndarray:
        """Force through (rigid, total) film per N of jaw force, ``(m, rows, cols, 2)`` for m moduli."""
        field = self._field
        on = field.coverage > 0
        modulus = self._effective_modulus(modulus)
        if self._nonlinearity > 0 and on.any():
            modulus = self._stiffen(np.broadcast_to(modulus, (jaw_force.size, *modulus.shape[1:])),
                                    jaw_force, on)
        m = modulus.shape[0]
        ratio = np.zeros(modulus.shape)
        ratio[:, on] = self._force_ratio(modulus[:, on])
        stiffness = np.zeros(modulus.shape)
        stiffness[:, on] = field.coverage[on] * modulus[:, on] / ratio[:, on]
        total_stiffness = stiffness.sum(axis=(1, 2))[:, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(total_stiffness > 0, stiffness / total_stiffness, 0.0)
        unit = np.empty((m, *modulus.shape[1:], 2))
        unit[..., RIGID_CHANNEL] = ratio * share
        unit[..., TOTAL_CHANNEL] = share
        return unit

    def _force_ratio(self, modulus: np.ndarray) -> np.ndarray:
        ratio = np.asarray(self._curve.force_ratio(modulus), dtype=float)
        if not np.all(np.isfinite(ratio)):
            bad = modulus[~np.isfinite(ratio)]
            raise InvalidValueError(
                f"the force-ratio curve has no value at {float(bad.flat[0]):.4g} kPa "
                "(a phantom modulus outside the curve's range)"
            )
        return ratio

    def _stiffen(self, modulus: np.ndarray, jaw_force: np.ndarray, on: np.ndarray) -> np.ndarray:
        """Strain-stiffened modulus E*(1 + beta*strain), strain = jaw displacement / thickness."""
        area_ratio = float(getattr(self._curve, "area_ratio", 11.6))
        rigid_area_mm2 = self._info.pitch_mm**2 / (1.0 + area_ratio)
        thickness = self._phantom.thickness_mm
        cover = self._field.coverage[on]
        base = modulus[:, on]
        current = base
        for _ in range(4):
            k_n_per_mm = cover * rigid_area_mm2 * current * 1e-3 / (thickness * self._force_ratio(current))
            strain = np.minimum(jaw_force / k_n_per_mm.sum(axis=1) / thickness, MAX_STRAIN)
            current = base * (1.0 + self._nonlinearity * strain[:, None])
        out = np.array(modulus)
        out[:, on] = current
        return out

    def with_settings(self, **changes) -> TissueSimulator:
        """A fresh simulator (frame 0) with the same settings except ``changes``."""
        settings = {
            "info": self._info, "curve": self._curve, "films": self._films, "profile": self._profile,
            "position_mm": self._position, "seed": self._seed, "nonlinearity": self.nonlinearity,
            "viscoelastic_gain": self.viscoelastic_gain, "viscoelastic_tau_s": self.viscoelastic_tau_s,
            "supersample": self._supersample,
        }
        settings.update(changes)
        phantom = settings.pop("phantom", self._phantom)
        return TissueSimulator(phantom, **settings)


def tissue_generator(name_or_path, info: DeviceInfo | None = None, *, seed: int = 0,
                     position_mm: tuple[float, float] | None = None,
                     profile: GraspProfile | None = None, **settings) -> TissueSimulator:
    """A ``TissueSimulator`` for a shipped phantom name or a phantom file (the emulator's hook).

    The device is the shipped device file's (ADC scale, pitch, films), with the
    rows, cols and rate of ``info`` when given. Without ``profile`` it holds and
    vibrates for ever at 10 Hz (streaming mode); without ``position_mm`` the jaw
    sits at the middle of the phantom.
    """
    from sim import defaults
    from sim.phantoms import load_phantom

    phantom = load_phantom(name_or_path)
    return TissueSimulator(phantom, defaults.device_info_like(info), seed=seed, position_mm=position_mm,
                           profile=profile or GraspProfile.hold_and_vibrate(), **settings)
