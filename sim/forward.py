"""The forward model: what a grasper jaw of PVDF taxels would deliver on a phantom.

Chain, per frame (vectorised over frames and taxels):

1. Grasp profile -> jaw force F(t) (close, squeeze to a target, hold with an
   optional 10 Hz vibration as in the paper's set-up, release; or a continuous
   hold-and-vibrate for streaming).
2. Jaw -> films: the contact model (``sim.contact``: each taxel's pillar and
   annulus resolved under the tissue, and the tissue, inclusions below the
   surface included, as a 3D elastic layer across the jaw) gives each taxel's
   rigid and total force per newton of jaw force, solved once per position
   (``sim.tissue_loads``). It never uses the calibration the pipeline inverts.
3. Tissue beyond linear elasticity, from the phantom file: neo-Hookean strain
   stiffening (the films integrate the tangent split over the load) and Prony
   relaxation E(t) = E (1 + sum g_i exp(-t/tau_i)): each branch adds the split's
   change at E (1 + g_i) on the jaw force high-passed at tau_i, so fast force
   changes see the stiffer instantaneous modulus and the rigid film leads the
   total film in phase at 10 Hz.
4. Films and charge amplifier: volts = sensitivity * high-pass(force),
   ``feedback.conditioning.HighPass`` with each film's time constant. Each
   film's sensitivity and time constant differ from the device file's by a
   fixed few percent (``film_mismatch``, ``tau_mismatch``; the pattern is the
   simulated device's own, seeded by its serial number ``device_serial``, and
   named in its device id: what a lab's equilibration of this device corrects).
   Then Gaussian noise in counts, ADC quantisation to int16 with saturation.

The jaw gap comes with every frame (``last_jaw_gaps_mm``): what a jaw encoder
would report. While the jaw squeezes it is the tissue's compressed thickness
(the neo-Hookean stretch at the mean pressure, ``TissueLoads.stretch``); while
the force is zero the jaw is off the tissue by the profile's opening.

Deterministic for a seed: frames depend only on the seed, the settings and the
frame index, not on how ``generate`` calls chop the stream.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from scipy.signal import lfilter

from devices.errors import InvalidValueError
from devices.errors import positive as _positive
from devices.frame_cycle import MIN_CYCLE_S, FrameCycle, cycle_fits
from devices.types import DeviceInfo
from feedback.conditioning import HighPass
from sim import defaults
from sim.contact import FaceGeometry
from sim.cycle import periodic_film_counts
from sim.films import FilmModel
from sim.grasp import GraspProfile
from sim.phantoms import Phantom, load_phantom
from sim.taxel_field import taxel_field
from sim.tissue_loads import TissueLoads

INT16_MIN, INT16_MAX = -32768, 32767
# Each film's gain and time constant about the device file's, relative standard deviation: the
# spread of Table 3's per-sample sensitivities (+-3 %, docs/pipeline.md) and of 1 % resistors with
# 2-5 % capacitors in the charge amplifiers (docs/simulator.md, "Films").
DEFAULT_FILM_MISMATCH = 0.03
DEFAULT_TAU_MISMATCH = 0.03
DEVICE_SERIAL = 13  # the simulated device's serial: its films' fixed pattern (not the noise seed)


def instance_id(device_id: str, serial: int) -> str:
    """The device id of one simulated instance of a device model: ``<model id>-sn<serial>``."""
    return f"{device_id}-sn{serial}"


def face_of(config, info: DeviceInfo | None = None) -> FaceGeometry:
    """The sensor face of a ``feedback.device_config.DeviceConfig`` (with ``info``'s shape, if given)."""
    info = info or config.info
    return FaceGeometry(info.rows, info.cols, info.pitch_mm, config.area_ratio,
                        config.compliant_modulus_kpa, config.compliant_thickness_mm, config.hinge_mm)


class TissueSimulator:
    """A ``FrameGenerator``: int16 counts of a jaw grasping a phantom (see the module doc).

    ``films`` (the PVDF/amplifier model) and ``face`` (pillars, annuli, compliant
    layer) default to the shipped device file's. ``set_position`` and ``set_profile`` may be called from any thread
    while another generates; they take effect at the next ``generate`` call.
    """

    def __init__(
        self,
        phantom: Phantom,
        info: DeviceInfo | None = None,
        *,
        films: FilmModel | None = None,
        face: FaceGeometry | None = None,
        profile: GraspProfile | None = None,
        position_mm: tuple[float, float] | None = None,
        seed: int = 0,
        film_mismatch: float = DEFAULT_FILM_MISMATCH,
        tau_mismatch: float = DEFAULT_TAU_MISMATCH,
        device_serial: int = DEVICE_SERIAL,
        supersample: int = 3,
        encoder_sd_mm: float | None = None,
    ) -> None:
        if info is None or films is None or face is None:
            dev_info, dev_films = defaults.device()
            info = info or dev_info
            films = films or dev_films
            face = face or face_of(defaults.device_config(), info)
            if encoder_sd_mm is None:
                encoder_sd_mm = defaults.device_config().gap_sd_mm
        if not isinstance(info, DeviceInfo):
            raise InvalidValueError(f"info must be a DeviceInfo, got {type(info).__name__}")
        if (face.rows, face.cols, face.pitch_mm) != (info.rows, info.cols, info.pitch_mm):
            face = FaceGeometry(info.rows, info.cols, info.pitch_mm, face.area_ratio,
                                face.compliant_modulus_kpa, face.compliant_thickness_mm, face.hinge_mm)
        self._face = face
        self._films = films
        self._phantom = phantom
        if not (isinstance(supersample, int) and 1 <= supersample <= 16):
            raise InvalidValueError(f"supersample must be an integer in 1..16, got {supersample!r}")
        self._supersample = supersample
        self._film_mismatch = _positive("film_mismatch", film_mismatch, allow_zero=True)
        self._tau_mismatch = _positive("tau_mismatch", tau_mismatch, allow_zero=True)
        for name, v in (("film_mismatch", film_mismatch), ("tau_mismatch", tau_mismatch)):
            if v > 0.2:
                raise InvalidValueError(f"{name} must be at most 0.2 (20 %), got {v!r}")
        if not (isinstance(device_serial, int) and device_serial >= 0):
            raise InvalidValueError(f"device_serial must be a non-negative integer, got {device_serial!r}")
        self._device_serial = device_serial
        self._base_info = info
        if self._film_mismatch > 0 or self._tau_mismatch > 0:  # an instance with films of its own
            info = DeviceInfo(info.rows, info.cols, info.sample_rate_hz, info.volts_per_count, info.pitch_mm,
                              instance_id(info.device_id, device_serial))
        self._info = info
        # Loads vary frame by frame only with a pulsing vessel or strain stiffening; otherwise
        # the per-taxel load per newton of jaw force is fixed for a position and profile.
        self._static = not phantom.pulsing and phantom.stiffening is None
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._lock = threading.Lock()
        self._frame = 0
        self._profile = profile or GraspProfile()
        self._profile_start_frame = 0
        self._jaw_table: tuple[int, int, np.ndarray] | None = None  # (lead frames, period frames, forces)
        self._gap_table: np.ndarray | None = None  # the jaw gap (mm) at each entry of the force table
        dt = 1.0 / info.sample_rate_hz
        # Prony branches: each a first-order high-pass of the jaw force (its own state).
        self._prony = tuple((g, np.array([tau / (tau + dt), -tau / (tau + dt)]),
                             np.array([1.0, -tau / (tau + dt)])) for g, tau in phantom.prony)
        self._prony_zi = np.zeros((len(self._prony), 1))
        spread = np.clip(np.random.default_rng(device_serial).standard_normal((2, *info.shape)), -3.0, 3.0)
        # the jaw encoder's own error: a fixed offset of the instance, within the device file's stated
        # standard uncertainty (the pipeline's thickness uncertainty is checked against it)
        self._encoder_sd_mm = _positive("encoder_sd_mm", 0.0 if encoder_sd_mm is None else encoder_sd_mm,
                                        allow_zero=True)
        self._gap_bias_mm = self._encoder_sd_mm * float(
            np.clip(np.random.default_rng(device_serial + 1).standard_normal(), -3.0, 3.0))
        self._film_gain = 1.0 + self._film_mismatch * spread[0]
        self._film_tau_s = films.tau_s * (1.0 + self._tau_mismatch * spread[1])
        self._volts_per_n = films.volts_per_newton((info.rows, info.cols)) * self._film_gain
        self._counts_per_volt = 1.0 / np.asarray(info.volts_per_count, dtype=np.float64)
        self._noise_rms = np.asarray(films.noise_counts_rms, dtype=np.float32)
        self._amplifier = HighPass(self._film_tau_s, info.sample_rate_hz, info.shape)
        self._unit_cache: np.ndarray | None = None
        self._loads: TissueLoads | None = None
        if position_mm is None:
            position_mm = (phantom.size_mm[0] / 2.0, phantom.size_mm[1] / 2.0)
        self._position = (0.0, 0.0)
        self._field = None
        self._last_gap_mm = float(phantom.thickness_mm)
        self._last_gaps: np.ndarray | None = None
        self.set_position(*position_mm)

    @classmethod
    def for_device(cls, phantom: Phantom, device_file=None, info: DeviceInfo | None = None,
                   **settings) -> TissueSimulator:
        """A simulator of the device a device file describes (None: the shipped one): its ADC, films,
        pitch and face (pillars, annuli); ``info`` may give it another shape or rate."""
        config = defaults.device_config(None if device_file is None else str(device_file))
        info = defaults.device_info_like(info, device_file)
        films = settings.pop("films", None) or FilmModel.from_device(config)
        settings.setdefault("encoder_sd_mm", config.gap_sd_mm)
        return cls(phantom, info, films=films, face=face_of(config, info), **settings)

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
            counts = self._volts_locked(n)
            noise = self._rng.standard_normal(shape, dtype=np.float32)
        counts *= self._counts_per_volt  # in place: the volts are this call's own array
        noise *= self._noise_rms
        counts += noise
        np.rint(counts, out=counts)
        np.clip(counts, INT16_MIN, INT16_MAX, out=counts)
        return counts.astype(np.int16)

    @property
    def face(self) -> FaceGeometry:
        return self._face

    @property
    def film_gain(self) -> np.ndarray:
        """``(rows, cols, 2)`` each film's sensitivity over the device file's (the mismatch)."""
        return self._film_gain.copy()

    @property
    def film_tau_s(self) -> np.ndarray:
        """``(rows, cols, 2)`` each film's amplifier time constant (s)."""
        return self._film_tau_s.copy()

    def jaw_gap_mm(self) -> float:
        """The jaw gap at the last generated frame (mm): the tissue's thickness less its squeeze."""
        with self._lock:
            return self._last_gap_mm

    def last_jaw_gaps_mm(self) -> np.ndarray | None:
        """The jaw gap (mm) at each frame of the last ``generate`` call (None before any)."""
        with self._lock:
            return self._last_gaps

    def jaw_gaps_mm(self, jaw_force_n: np.ndarray) -> np.ndarray:
        """The jaw gap (mm) at the given jaw forces while squeezing, at the current position."""
        with self._lock:
            force = np.asarray(jaw_force_n, dtype=float)
            return self._loads.jaw_gap_mm(force, np.zeros_like(force), self._profile.open_stroke_mm)

    # --- controls ---------------------------------------------------------------------

    @property
    def phantom(self) -> Phantom:
        return self._phantom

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
        loads = TissueLoads(self._phantom, self._info, self._face, x_mm, y_mm)
        loads.prepare(self._max_force_n())  # solved here, in the caller's thread, not in generate()
        with self._lock:
            self._position = (x_mm, y_mm)
            self._field = field
            self._loads = loads
            self._unit_cache = None
            self._gap_table = None

    def set_profile(self, profile: GraspProfile, restart: bool = True) -> None:
        """Use another grasp profile; with ``restart`` it begins at the next frame (a new grasp)."""
        with self._lock:
            self._profile = profile
            self._unit_cache = None
            self._jaw_table = None
            self._gap_table = None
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

    def _volts_locked(self, n: int) -> np.ndarray:
        """Film voltages ``(n, rows, cols, 2)`` of the next n frames (advances the frame count)."""
        info = self._info
        frames = self._frame + np.arange(n)
        k = frames - self._profile_start_frame
        index = self._table_index(k)
        jaw_force = self._jaw_force_at(k, index)
        self._frame += n
        self._last_gaps = self._jaw_gaps_locked(k, jaw_force, index)
        if n == 0:
            return np.zeros((0, *info.shape))
        self._last_gap_mm = float(self._last_gaps[-1])
        loads = self._loads
        if self._static:
            if self._unit_cache is None:
                self._unit_cache = loads.unit()
            forces = jaw_force[:, None, None, None] * self._unit_cache  # unit: N per film per jaw N
        elif self._phantom.stiffening is not None:
            forces = loads.stiffened_film_forces(jaw_force, self._max_force_n())
        else:
            forces = jaw_force[:, None, None, None] * loads.pulsing_units(frames / info.sample_rate_hz)
        if self._prony:
            forces = forces + self._relaxation(jaw_force, loads)
        y = self._amplifier(forces)
        y *= self._volts_per_n
        return y

    def _relaxation(self, jaw_force: np.ndarray, loads: TissueLoads) -> np.ndarray:
        """Prony branches: split change at E (1 + g_i), times the jaw force high-passed at tau_i."""
        base = loads.unit()
        extra = np.zeros((jaw_force.size, *base.shape))
        for i, (g, b, a) in enumerate(self._prony):
            hp, self._prony_zi[i] = lfilter(b, a, jaw_force, zi=self._prony_zi[i])
            extra += hp[:, None, None, None] * (loads.unit(1.0 + g) - base)
        return extra

    def _max_force_n(self) -> float:
        p = self._profile
        return p.target_force_n + p.vibration_n

    def _jaw_force_locked(self, k: np.ndarray) -> np.ndarray:
        """Jaw force at profile frames k >= 0, from a table of one period when the period is whole frames.

        A repeating grasp repeats every ``period_s``; a continuous hold repeats every
        vibration period after closing. When that is a whole number of frames the
        force is looked up (what makes small blocks cheap); otherwise computed.
        """
        return self._jaw_force_at(k, self._table_index(k))

    def _jaw_force_at(self, k: np.ndarray, index: np.ndarray | None) -> np.ndarray:
        if index is None:
            return self._profile.force_n(k / self._info.sample_rate_hz)
        return self._jaw_table[2][index]

    def _table_index(self, k: np.ndarray) -> np.ndarray | None:
        """Where profile frames k fall in the force table (None: no table, the period is no whole frames)."""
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
        lead_n, period_n, _ = self._jaw_table
        if period_n == 0:
            return None
        return np.where(k < lead_n, k, lead_n + (k - lead_n) % period_n)

    def _jaw_gaps_locked(self, k: np.ndarray, jaw_force: np.ndarray, index: np.ndarray | None) -> np.ndarray:
        """The jaw gap (mm) at profile frames k, from a table beside the force table when there is one.

        The gap solves the neo-Hookean stretch by Newton iterations, a dozen numpy
        passes each: ~0.3 ms a call whatever the array size, most of an emulator's
        2-frame batch at 16x8. The gap is a function of the jaw force and the
        opening, both periodic with the force table, so it is solved once per table.
        """
        rate = self._info.sample_rate_hz
        stroke = self._profile.open_stroke_mm
        if index is None:
            return self._loads.jaw_gap_mm(jaw_force, self._profile.opening(k / rate), stroke) + self._gap_bias_mm
        if self._gap_table is None:
            table = self._jaw_table[2]
            self._gap_table = self._loads.jaw_gap_mm(
                table, self._profile.opening(np.arange(table.size) / rate), stroke) + self._gap_bias_mm
        return self._gap_table[index]

    def frame_cycle(self, min_s: float = MIN_CYCLE_S) -> FrameCycle | None:
        """The stream from frame 0 as one steady-state period of the grasp repeated, for ``palpate emulate``.

        None when it does not repeat: a continuous hold, a period of no whole frames,
        a pulsing vessel, or a cycle beyond ``devices.frame_cycle.MAX_CYCLE_BYTES``.
        The noise is a table of ``min_s`` at least (``FrameCycle.from_period``).
        """
        with self._lock:
            p = self._profile
            if p.continuous or not p.repeat or self._phantom.pulsing or self._frame != 0:
                return None
            k = np.arange(int(round(p.period_s * self._info.sample_rate_hz)))
            index = self._table_index(k)
            if index is None or not cycle_fits(self._info, k.size, min_s):
                return None
            force = self._jaw_force_at(k, index)
            gaps = self._jaw_gaps_locked(k, force, index)
            loads, top = self._loads, self._max_force_n()
            if self._static:
                unit = loads.unit()
                film_forces = lambda s, e, f: f[:, None, None, None] * unit  # noqa: E731
            else:
                film_forces = lambda s, e, f: loads.stiffened_film_forces(f, top)  # noqa: E731
            relaxation = tuple((g, tau, loads.unit(1.0 + g) - loads.unit()) for g, tau in self._phantom.prony)
            clean = periodic_film_counts(force, film_forces, relaxation, self._film_tau_s,
                                         self._info.sample_rate_hz, self._volts_per_n * self._counts_per_volt)
            return FrameCycle.from_period(self._info, clean, self._noise_rms, self._seed, gaps, min_s)

    def with_settings(self, **changes) -> TissueSimulator:
        """A fresh simulator (frame 0) with the same settings except ``changes``."""
        settings = {
            "info": self._base_info, "films": self._films, "face": self._face, "profile": self._profile,
            "position_mm": self._position, "seed": self._seed,
            "film_mismatch": self._film_mismatch, "tau_mismatch": self._tau_mismatch,
            "device_serial": self._device_serial, "supersample": self._supersample,
            "encoder_sd_mm": self._encoder_sd_mm,
        }
        settings.update(changes)
        phantom = settings.pop("phantom", self._phantom)
        return TissueSimulator(phantom, **settings)


def tissue_generator(name_or_path, info: DeviceInfo | None = None, *, seed: int = 0,
                     position_mm: tuple[float, float] | None = None,
                     profile: GraspProfile | None = None, device_file=None, **settings) -> TissueSimulator:
    """A ``TissueSimulator`` for a shipped phantom name or a phantom file (the emulator's hook).

    The device is the device file's (the shipped one by default: ADC scale, pitch,
    films, face), with the rows, cols and rate of ``info`` when given. Without
    ``profile`` it holds and vibrates for ever at 10 Hz (streaming mode); without
    ``position_mm`` the jaw sits at the middle of the phantom.
    """
    phantom = load_phantom(name_or_path)
    return TissueSimulator.for_device(phantom, device_file, info, seed=seed, position_mm=position_mm,
                                      profile=profile or GraspProfile.hold_and_vibrate(), **settings)
