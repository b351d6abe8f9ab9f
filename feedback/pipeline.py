"""From ADC counts to a per-taxel stiffness map, contact, alerts and cue decisions.

Signal chain per taxel (docs/pipeline.md has the reasoning and the numbers):

1. counts -> newtons through each film: ``counts * volts_per_count / sensitivity``.
   Saturated (|count| >= 32767) or non-finite samples are invalid: left out of
   the window and latched as a fault on the taxel until the next tare.
2. Dynamic force ratio: over a sliding window (``window_s``, advanced every
   ``hop_s``) the least-squares slope of rigid-film force against total-film
   force, from running per-hop sums. Both films pass through the same charge
   amplifier high-pass, which keeps their proportion, so the slope is read on
   the high-passed signals directly and needs no integration.
3. Quality gate: a reading needs contact, a full window of valid samples, a
   dynamic amplitude (RMS of the total force) of at least ``min_amplitude_n``
   and ``R^2 >= min_r2``; otherwise the taxel says "no reading".
4. Quasi-static force: the amplifier's high-pass inverted (in closed form per
   hop), with drift control: out of contact it relaxes to zero (``leak_s``),
   and a tare resets it, for contact, the force display and the overforce alarm.
5. Ratio -> modulus with an interval (calibrated curve) -> softness class
   (with hysteresis); tooth protrusion from the sensor model.
6. Alerts and cue decisions once per hop.

Answers do not depend on how the stream is cut into blocks: frames wait until
their hop (counted in frames) is complete, hop sums of integer counts are exact
in float64, the reconstruction carries its state from hop to hop, and a tare
takes effect at a hop boundary. The hops a block completes are mapped together
(one curve inversion, one neighbour pass), then classified and alerted in order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from devices.errors import InvalidValueError
from devices.types import FrameBlock, SourceState
from feedback.alerts import AlertMonitor, AlertSettings, AlertUpdate, neighbour_median_kpa
from feedback.cues import CueDecider, CueSettings, tones_for
from feedback.device_config import DeviceConfig, load_device_config
from feedback.model import solve_sensor
from feedback.types import NO_CLASS, Flag, TactileMap, Tone

SATURATED_COUNT = 32767  # |count| at or above this is clipped by the ADC


class ModulusEstimateLike(Protocol):
    modulus_kpa: np.ndarray
    lo_kpa: np.ndarray
    hi_kpa: np.ndarray
    flag: np.ndarray


class CurveLike(Protocol):
    """What the pipeline needs of ``feedback.calibration.CalibratedCurve``."""

    def force_ratio(self, modulus_kpa): ...

    def invert(self, ratio, ratio_se=None) -> ModulusEstimateLike: ...


class ClassesLike(Protocol):
    """What the pipeline needs of ``feedback.classes.SoftnessClasses``."""

    names: tuple[str, ...]
    hardest: int

    def classify(self, modulus_kpa, flag, previous=None) -> np.ndarray: ...

    # Optional: classify_hops(modulus_kpa, flag, previous) for k hops at once (see _classify_hops).


@dataclass(frozen=True)
class PipelineSettings:
    """Window, gate, contact and drift-control settings (forces in N per taxel unless said)."""

    window_s: float = 0.5
    hop_s: float = 0.025
    min_amplitude_n: float = 0.003
    min_r2: float = 0.8
    interval_z: float = 1.96
    contact_on_n: float = 0.02
    contact_off_n: float = 0.01
    leak_s: float = 10.0
    auto_tare_s: float = 2.0
    offset_settle_tau: float = 4.0
    quiet_amplitude_n: float = 0.002
    alerts: AlertSettings = field(default_factory=AlertSettings)
    cues: CueSettings = field(default_factory=CueSettings)

    def __post_init__(self) -> None:
        for name in ("window_s", "hop_s", "min_amplitude_n", "contact_on_n", "contact_off_n",
                     "leak_s", "auto_tare_s", "quiet_amplitude_n", "offset_settle_tau"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and v > 0):
                raise InvalidValueError(f"pipeline setting {name} must be positive, got {v!r}")
        if not (isinstance(self.interval_z, int | float) and 0 < self.interval_z < 10):
            raise InvalidValueError(f"pipeline setting interval_z must be in (0, 10), got {self.interval_z!r}")
        if not 0.0 <= self.min_r2 < 1.0:
            raise InvalidValueError(f"pipeline setting min_r2 must be in [0, 1), got {self.min_r2!r}")
        if self.contact_off_n > self.contact_on_n:
            raise InvalidValueError("pipeline setting contact_off_n must not exceed contact_on_n")
        if self.window_s < self.hop_s:
            raise InvalidValueError("pipeline setting window_s must be at least hop_s")

    def frames(self, sample_rate_hz: float) -> tuple[int, int]:
        """(hop_frames, window_hops) at a sample rate; the window is a whole number of hops."""
        hop = max(1, int(round(self.hop_s * sample_rate_hz)))
        hops = max(1, int(round(self.window_s * sample_rate_hz / hop)))
        return hop, hops


# Slots of the per-hop integer sums, in counts (x = total film, y = rigid film):
# the first _K go into the window ring (regression), the last _Q feed the
# quasi-static reconstruction (held counts h and their within-hop moments).
_N, _SX, _SY, _SXX, _SXY, _SYY, _BAD = range(7)
_K = 7
_S1R, _S1T, _S0R, _S0T = range(_K, _K + 4)
_Q = 4


@dataclass(frozen=True, eq=False)
class _Hops:
    """What k closed hops hand to the map stage (arrays ``(k, ...)``)."""

    times_s: np.ndarray
    forces: np.ndarray  # (k, 2, rows, cols) quasi-static N, rigid and total film
    grasp_n: np.ndarray
    contact: np.ndarray
    latched: np.ndarray
    invalid: np.ndarray
    slope: np.ndarray
    se: np.ndarray
    r2: np.ndarray
    amplitude_n: np.ndarray
    gate: np.ndarray


class Pipeline:
    """Blocks of frames in, one ``TactileMap`` per completed hop out.

    ``curve`` and ``classes`` default to the shipped calibration and classes;
    tests inject their own. Not thread-safe: call it from one thread.
    """

    def __init__(self, device: DeviceConfig | None = None, curve: CurveLike | None = None,
                 classes: ClassesLike | None = None, settings: PipelineSettings | None = None) -> None:
        if device is None:
            device = load_device_config()
        if curve is None:
            from feedback.calibration import load_calibration

            curve = load_calibration()
        if classes is None:
            from feedback.classes import load_classes

            classes = load_classes()
        self.curve = curve
        self.classes = classes
        self.settings = settings or PipelineSettings()
        hardest = getattr(classes, "hardest", None)
        self.alerts = AlertMonitor(self.settings.alerts, None if hardest is None else int(hardest),
                                   hop_s=self.settings.hop_s)  # the exact hop is set by reset
        self.cue_decider = CueDecider(self.settings.cues)
        self._state = SourceState.STREAMING
        self.latest: TactileMap | None = None
        self.reset(device)

    # ------------------------------------------------------------------ state

    @property
    def hop_frames(self) -> int:
        return self._hop

    @property
    def window_frames(self) -> int:
        return self._hop * self._hops

    @property
    def source_state(self) -> SourceState:
        return self._state

    def reset(self, device: DeviceConfig | None = None) -> None:
        """Forget all history: a new stream, or a new device (shape) when ``device`` is given."""
        if device is not None:
            self.device = device
            self._hop, self._hops = self.settings.frames(device.sample_rate_hz)
            if self._hop * self._hops < 10:
                raise InvalidValueError(
                    f"pipeline setting window_s = {self.settings.window_s:g} s holds fewer than 10 "
                    f"frames at {device.sample_rate_hz:g} Hz; a slope needs more")
            npc = device.newtons_per_count  # (rows, cols, 2)
            self._npc_r = npc[..., 0]
            self._npc_t = npc[..., 1]
            self._full_scale_total_n = device.full_scale_n[..., 1]
            self._a = 1.0 / (device.tau_s * device.sample_rate_hz)  # dt / tau
            self._rho_hop = math.exp(-self._hop / (self.settings.leak_s * device.sample_rate_hz))
            self._tooth = _ToothTable(device.area_ratio,
                                      float(getattr(self.curve, "flexibility", 0.0) or 0.0))
            self._hop_positions = np.arange(self._hop, dtype=np.float64)
            self.alerts.set_hop_s(self._hop / device.sample_rate_hz)  # durations in whole hops
        shape = (self.device.rows, self.device.cols)
        taxels = self.device.rows * self.device.cols
        self._shape = shape
        self._history = np.zeros((0, _K, taxels))  # sums of the last hops, oldest first
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []  # frames of the open hop
        self._frames = 0
        self._hop_index = 0
        # Quasi-static reconstruction, in counts, per channel (0 rigid, 1 total).
        self._offset = np.zeros((2, taxels))  # ADC offset (counts), set at tare
        self._q = np.zeros((2, taxels))  # reconstructed force after the last hop
        self._last_held = np.zeros((2, taxels))  # last valid count of the stream
        self._hop_end_held = np.zeros((2, taxels))  # ... at the last hop end
        self._latched = np.zeros(taxels, dtype=bool)
        self._contact = np.zeros(shape, dtype=bool)
        self._class = np.full(shape, NO_CLASS, dtype=np.int8)
        self._quiet_hops = 0
        self._hops_since_tare = 0
        self._tare_pending = False
        self._clock = (0.0, 0.0)  # (host s, device s) of the newest frame
        self._checked_info = None
        self.device_mismatch: str | None = None  # what the frames declare unlike the device file
        self.alerts.reset()
        self.cue_decider.reset()
        self.latest = None

    def tare(self) -> None:
        """Zero every taxel at the next hop boundary (take it with the jaw open and still)."""
        self._tare_pending = True

    def set_source_state(self, state: SourceState, time_s: float, reason: str = "") -> TactileMap | None:
        """Tell the pipeline what the source is doing; returns a "no data" map unless it streams.

        Stalled or disconnected raises the sensor-lost alert; connecting shows
        "no data" without raising it (a lost sensor stays lost); stopped clears
        every alert, silently.

        ``time_s`` is on the device clock of the maps (``TactileMap.time_s``);
        ``device_time_s(time.monotonic())`` extrapolates it from the last block.
        Call it again on every poll while the source is lost: the sensor-lost cue
        repeats. Back to streaming, the window starts afresh (no reading for one
        window) and the next map clears the sensor-lost alert.
        """
        if not isinstance(state, SourceState):
            raise InvalidValueError(f"state must be a SourceState, got {state!r}")
        time_s = float(time_s)
        was_live = self._state.is_live
        self._state = state
        if state.is_live:
            if not was_live:
                self._restart_window()
            return None
        if state in (SourceState.STALLED, SourceState.DISCONNECTED):
            upd = self.alerts.set_sensor_lost(True, time_s, reason or state.value)
            cues = self.cue_decider.update(time_s, upd.active, upd.edges)
        elif state is SourceState.STOPPED:  # stopped on purpose: nothing to warn about
            upd = self.alerts.clear_all(time_s, reason or "source stopped")
            self.cue_decider.reset()
            cues = ()
        else:  # connecting: no data yet, and a lost sensor stays lost until it streams
            upd = AlertUpdate(self.alerts.active, ())
            cues = self.cue_decider.update(time_s, upd.active, ())
        self.latest = self._empty_map(time_s, upd, cues)
        return self.latest

    def device_time_s(self, host_time_s: float) -> float:
        """A host time (``time.monotonic()``) on the device clock of the last block."""
        host, device = self._clock
        return device + (float(host_time_s) - host)

    def _restart_window(self) -> None:
        self._history = self._history[:0]
        self._pending = []

    # ---------------------------------------------------------------- stream

    def process(self, block: FrameBlock | np.ndarray) -> list[TactileMap]:
        """Feed consecutive frames; returns the maps of the hops completed inside this block.

        ``block`` is a ``FrameBlock`` of this device, or raw counts ``(n, rows, cols, 2)``
        (integers; floats are rounded, NaN marks a bad sample), whose frame
        times are then counted from the first frame at the device rate.
        """
        counts, times_s, valid = self._unpack(block)
        if counts.shape[0] == 0:
            return []
        self._frames += counts.shape[0]
        # Frames wait until their hop is complete, so every hop is summed in one piece.
        if self._pending:
            pc, pt, pv = zip(*self._pending, strict=True)
            if valid is not None or any(v is not None for v in pv):
                ones = [np.ones((c.shape[0], c.shape[2]), dtype=bool) if v is None else v
                        for c, v in zip((*pc, counts), (*pv, valid), strict=True)]
                valid = np.concatenate(ones)
            counts = np.concatenate((*pc, counts))
            times_s = np.concatenate((*pt, times_s))
            self._pending = []
        n = counts.shape[0]
        hop = self._hop
        k = n // hop  # hops completed now
        m = k * hop
        if m < n:
            self._pending.append((counts[m:], times_s[m:], None if valid is None else valid[m:]))
        if k == 0:
            return []
        counts, times_s = counts[:m], times_s[:m]
        taxels = counts.shape[2]
        rigid = counts[:, 0]
        total = counts[:, 1]
        if valid is not None:
            valid = valid[:m]
            if valid.all():
                valid = None
        if valid is None:
            held_r, held_t = rigid, total
            vr, vt = rigid, total
        else:
            # Invalid samples: left out of the regression; the integrator holds the last valid one.
            idx = np.where(valid, np.arange(m)[:, None], -1)
            np.maximum.accumulate(idx, axis=0, out=idx)
            have = idx >= 0
            safe = np.maximum(idx, 0)
            held_r = np.where(have, np.take_along_axis(rigid, safe, 0), self._last_held[0])
            held_t = np.where(have, np.take_along_axis(total, safe, 0), self._last_held[1])
            vr = np.where(valid, rigid, 0.0)
            vt = np.where(valid, total, 0.0)
        shape3 = (k, hop, taxels)
        hop_sums = _hop_sums(vt.reshape(shape3), vr.reshape(shape3), held_t.reshape(shape3),
                             held_r.reshape(shape3), None if valid is None else valid.reshape(shape3),
                             self._hop_positions)
        ends = np.arange(hop, m + 1, hop)
        last = np.stack([held_r[ends - 1], held_t[ends - 1]], axis=1)  # (k, 2, taxels)
        self._last_held = last[-1]
        hops = self._close_hops(hop_sums, times_s[ends - 1], last)
        maps = self._maps(hops)
        self.latest = maps[-1]
        return maps

    def _unpack(self, block) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Counts as float64 ``(n, 2, taxels)``, frame times (s), and a validity mask (None: all valid)."""
        rows, cols = self.device.rows, self.device.cols
        if isinstance(block, FrameBlock):
            self.device.check_block(block)
            if block.info != self._checked_info:
                self._checked_info = block.info
                self.device_mismatch = self.device.mismatch(block.info)
            raw = block.counts
            times_s = block.device_time_us.astype(np.float64) * 1e-6
            if len(block):
                self._clock = (float(block.host_time_s[-1]), float(times_s[-1]))
        else:
            raw = np.asarray(block)
            if raw.ndim != 4 or raw.shape[1:] != (rows, cols, 2):
                raise InvalidValueError(
                    f"frames of shape {raw.shape} do not match device {self.device.info.device_id} "
                    f"(n, {rows}, {cols}, 2)"
                )
            if not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
                raise InvalidValueError(f"frame counts must be numbers, got dtype {raw.dtype}")
            times_s = (self._frames + np.arange(raw.shape[0])) / self.device.sample_rate_hz
            if raw.shape[0]:
                self._clock = (float(times_s[-1]), float(times_s[-1]))  # no host times: one clock
        n = raw.shape[0]
        flat = raw.reshape(n, rows * cols, 2)
        ok = None
        if np.issubdtype(flat.dtype, np.floating):
            finite = np.isfinite(flat)
            flat = np.clip(np.where(finite, np.round(flat), 0.0), -SATURATED_COUNT - 1, SATURATED_COUNT)
            ok = finite.all(axis=-1)
        if n and (flat.max() >= SATURATED_COUNT or flat.min() <= -SATURATED_COUNT):
            unsat = (np.abs(flat.astype(np.int32)) < SATURATED_COUNT).all(axis=-1)
            ok = unsat if ok is None else ok & unsat
        if ok is not None and ok.all():
            ok = None
        counts = np.empty((n, 2, rows * cols))  # channel-first, each channel contiguous per frame
        counts[:, 0] = flat[:, :, 0]
        counts[:, 1] = flat[:, :, 1]
        return counts, times_s, ok

    def _close_hops(self, hop_sums: np.ndarray, times_s: np.ndarray, last_held: np.ndarray) -> _Hops:
        """Close k hops: window regression (vectorised), then force, contact and tare hop by hop."""
        st = self.settings
        k = hop_sums.shape[0]
        shape = self._shape
        w_hops = self._hops
        # Window sums of each new hop over the last w_hops hop sums (exact: integer-valued floats).
        hist = np.concatenate([self._history, hop_sums[:, :_K]])
        fill0 = self._history.shape[0]
        padded = np.concatenate([np.zeros((w_hops - 1, *hist.shape[1:])), hist])
        windows = np.lib.stride_tricks.sliding_window_view(padded, w_hops, axis=0)[fill0:fill0 + k]
        w = windows.sum(axis=-1).reshape(k, _K, *shape)
        self._history = hist[-w_hops:]
        full = fill0 + np.arange(1, k + 1) >= w_hops
        nv = w[:, _N]
        with np.errstate(invalid="ignore", divide="ignore"):
            sx, sy = w[:, _SX], w[:, _SY]
            sxx = w[:, _SXX] - sx * sx / nv
            sxy = w[:, _SXY] - sx * sy / nv
            syy = w[:, _SYY] - sy * sy / nv
            slope_counts = sxy / sxx
            resid = np.maximum(syy - slope_counts * sxy, 0.0)
            se_counts = np.sqrt(resid / (nv - 2) / sxx)
            r2 = sxy * sxy / (sxx * syy)
            amplitude = np.sqrt(np.maximum(sxx, 0.0) / nv) * self._npc_t
            window_bad = w[:, _BAD] > 0
            quality = ((nv > 2) & (sxx > 0) & np.isfinite(slope_counts) & ~window_bad
                       & (amplitude >= st.min_amplitude_n) & (r2 >= st.min_r2) & full[:, None, None])
            quiet = np.where(window_bad, True, amplitude < st.quiet_amplitude_n).all(axis=(1, 2)) & full
        scale = self._npc_r / self._npc_t  # counts slope -> newton slope

        npc = np.stack([self._npc_r.ravel(), self._npc_t.ravel()])
        taxels = npc.shape[1]
        forces = np.empty((k, 2, taxels))
        contact = np.empty((k, taxels), dtype=bool)
        latched = np.empty((k, taxels), dtype=bool)
        bad = hop_sums[:, _BAD] > 0
        was_contact = self._contact.ravel()
        terms, first = None, 0
        for j in range(k):
            if terms is None:  # (again after a tare that moved the offsets)
                terms, first = self._reconstruction_terms(hop_sums[j:], last_held[j:]), j
            before, mean_a, mean_b, end_a, end_b = (t[j - first] for t in terms)
            self._latched |= bad[j]
            # Quasi-static force over the hop (counts), the inverse high-pass in closed form.
            base = self._q - before
            mean_q = base + mean_a + mean_b
            end_q = base + end_a + end_b
            self._hop_end_held = last_held[j]
            f = mean_q * npc
            total = f[1]
            c = ((total >= st.contact_on_n) | (was_contact & (total >= st.contact_off_n))) & ~self._latched
            was_contact = c
            forces[j], contact[j], latched[j] = f, c, self._latched
            # Drift control: taxels out of contact relax to zero; a held force does not.
            self._q = np.where(c, end_q, self._rho_hop * end_q)
            self._auto_tare_check(bool(quiet[j]) and not c.any())
            if self._tare_pending:
                self._apply_tare(last_held[j], w[j])
                terms = None
        forces = forces.reshape(k, 2, *shape)
        contact = contact.reshape(k, *shape)
        latched = latched.reshape(k, *shape)
        self._contact = contact[-1].copy()
        shown = np.where(latched, self._full_scale_total_n, np.maximum(forces[:, 1], 0.0))
        grasp = shown.reshape(k, -1).sum(axis=1)
        gate = quality & contact
        invalid = latched | window_bad
        return _Hops(times_s, forces, grasp, contact, latched, invalid,
                     slope_counts * scale, se_counts * scale, r2, amplitude, gate)

    def _reconstruction_terms(self, hop_sums: np.ndarray, last_held: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per-hop terms of the inverse high-pass that do not depend on its running state.

        For hops ``(k, ...)`` at the current offsets: the held count before each
        hop, the two terms of the hop-mean force and the two of the hop-end force
        (kept apart so each hop adds them in the same order as ever).
        """
        h = self._hop
        s0 = hop_sums[:, _S0R:_S0T + 1] - h * self._offset
        s1 = hop_sums[:, _S1R:_S1T + 1] - (h * (h - 1) / 2) * self._offset
        before = np.concatenate([self._hop_end_held[None], last_held[:-1]]) - self._offset
        return (before, s0 / h, (self._a / h) * (h * s0 - s1), last_held - self._offset, self._a * s0)

    def _apply_tare(self, last_held: np.ndarray, window: np.ndarray | None = None) -> None:
        """Reconstruction to zero and faults cleared; ADC offsets re-read only once settled.

        The window mean of a film is its ADC offset only when the amplifier has
        forgotten every earlier change, i.e. after ``offset_settle_tau`` time
        constants without contact or signal; before that it still holds the tail
        of the last release, so offsets are left alone.
        """
        settled = self._quiet_hops * self._hop >= (
            self.settings.offset_settle_tau * self.device.tau_s * self.device.sample_rate_hz)
        if settled and window is not None:
            w = window.reshape(_K, -1)
            nv = w[_N]
            good = nv > 0
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.stack([w[_SY] / nv, w[_SX] / nv])
            self._offset = np.where(good, mean, self._offset)
        self._q[...] = 0.0
        self._hop_end_held = last_held
        self._latched[...] = False
        self._tare_pending = False
        self._hops_since_tare = 0

    # ------------------------------------------------------------------- maps

    def _maps(self, hops: _Hops) -> list[TactileMap]:
        """Maps of closed hops: one inversion and one neighbour pass for all, then classes and alerts."""
        st = self.settings
        k = len(hops.times_s)
        shape = (k, *self._shape)
        gate, slope, se = hops.gate, hops.slope, hops.se
        ratio = np.full(shape, np.nan)
        ratio_se = np.full(shape, np.nan)
        modulus = np.full(shape, np.nan)
        lo = np.full(shape, np.nan)
        hi = np.full(shape, np.nan)
        tooth = np.full(shape, np.nan)
        flag = np.full(shape, int(Flag.NO_READING), dtype=np.int8)
        if gate.any():
            r, e = slope[gate], se[gate]
            ratio[gate] = r
            ratio_se[gate] = e
            est = self.curve.invert(r, st.interval_z * e)
            flag[gate] = np.asarray(est.flag, dtype=np.int8)
            ok = flag[gate] == Flag.OK
            modulus[gate] = np.where(ok, est.modulus_kpa, np.nan)
            lo[gate] = np.where(ok, est.lo_kpa, np.nan)
            hi[gate] = np.where(ok, est.hi_kpa, np.nan)
            tooth[gate] = self._tooth(r)
        contact = hops.contact
        usable = contact & (flag == Flag.OK)
        median, count = neighbour_median_kpa(modulus, usable, st.alerts.hard_radius_taxels)
        live = self._state.is_live
        rigid_n = np.where(hops.latched, np.nan, hops.forces[:, 0])
        total_n = np.where(hops.latched, np.nan, hops.forces[:, 1])
        r2 = np.where(np.isfinite(hops.r2), hops.r2, np.nan)
        amplitude = np.where(np.isfinite(hops.amplitude_n), hops.amplitude_n, np.nan)
        invalid = hops.invalid.copy()
        for a in (ratio, ratio_se, modulus, lo, hi, tooth, flag, contact, rigid_n, total_n, r2,
                  amplitude, invalid):
            a.flags.writeable = False
        tones = tones_for(st.cues, modulus, flag, contact, hops.grasp_n, live)
        if (flag == Flag.OK).any() or (self._class != NO_CLASS).any():
            klass = _classify_hops(self.classes, modulus, flag, self._class)
        else:  # nothing to classify and nothing to hold
            klass = np.full(shape, NO_CLASS, dtype=np.int8)
        klass.flags.writeable = False
        self._class = klass[-1]
        if live:
            marks = self.alerts.hard_taxels_hops(modulus, klass, flag, contact, (median, count))
        maps = []
        for i in range(k):
            time_s = float(hops.times_s[i])
            grasp = float(hops.grasp_n[i])
            if live:
                upd = self.alerts.update_marked(time_s, grasp, modulus[i], marks[i])
                if self.alerts.sensor_lost:
                    lost = self.alerts.set_sensor_lost(False, time_s)
                    upd = AlertUpdate(lost.active, upd.edges + lost.edges)
            else:
                # frames still queued from before the loss: they must not raise force or
                # inclusion alerts again once set_source_state declared them unknown
                upd = AlertUpdate(self.alerts.active, ())
            cues = self.cue_decider.update(time_s, upd.active, upd.edges)
            tone = tones[i]
            self._hop_index += 1
            maps.append(TactileMap(
                info=self.device.info,
                time_s=time_s,
                live=live,
                source_state=self._state,
                rigid_force_n=rigid_n[i],
                total_force_n=total_n[i],
                grasp_force_n=grasp,
                force_ratio=ratio[i],
                force_ratio_se=ratio_se[i],
                modulus_kpa=modulus[i],
                modulus_lo_kpa=lo[i],
                modulus_hi_kpa=hi[i],
                class_index=klass[i],
                flag=flag[i],
                contact=contact[i],
                quality_r2=r2[i],
                amplitude_n=amplitude[i],
                tooth_protrusion=tooth[i],
                alerts=upd.active,
                cues=cues,
                tone=tone,
                invalid=invalid[i],
                edges=upd.edges,
                hop_index=self._hop_index,
            ))
        return maps

    def _auto_tare_check(self, quiet: bool) -> None:
        """Tare after ``auto_tare_s`` without contact or dynamic signal, and again every ``auto_tare_s``."""
        self._quiet_hops = self._quiet_hops + 1 if quiet else 0
        self._hops_since_tare += 1
        need = self.settings.auto_tare_s * self.device.sample_rate_hz
        if quiet and min(self._quiet_hops, self._hops_since_tare) * self._hop >= need:
            self._tare_pending = True

    def _empty_map(self, time_s: float, upd: AlertUpdate, cues) -> TactileMap:
        shape = self._shape
        nan = _ro(np.full(shape, np.nan))
        return TactileMap(
            info=self.device.info,
            time_s=time_s,
            live=False,
            source_state=self._state,
            rigid_force_n=nan,
            total_force_n=nan,
            grasp_force_n=float("nan"),
            force_ratio=nan,
            force_ratio_se=nan,
            modulus_kpa=nan,
            modulus_lo_kpa=nan,
            modulus_hi_kpa=nan,
            class_index=_ro(np.full(shape, NO_CLASS, dtype=np.int8)),
            flag=_ro(np.full(shape, int(Flag.NO_READING), dtype=np.int8)),
            contact=_ro(np.zeros(shape, dtype=bool)),
            quality_r2=nan,
            amplitude_n=nan,
            tooth_protrusion=nan,
            alerts=upd.active,
            cues=tuple(cues),
            tone=Tone(0.0, 0.0),
            invalid=_ro(np.zeros(shape, dtype=bool)),
            edges=upd.edges,
            hop_index=self._hop_index,
        )


def _hop_sums(vt, vr, ht, hr, valid, pos) -> np.ndarray:
    """Per-hop sums ``(h, _K + _Q, taxels)`` of frames ``(h, m, taxels)``; ``pos`` = (m,) positions.

    Counts are integers held in float64, and every sum stays far below 2**53,
    so the sums are exact: the same whatever order (or chopping) they are taken in.
    """
    h, m, t = vt.shape
    out = np.empty((h, _K + _Q, t))
    out[:, _SX] = vt.sum(axis=1)
    out[:, _SY] = vr.sum(axis=1)
    out[:, _SXX] = np.einsum("hft,hft->ht", vt, vt)
    out[:, _SXY] = np.einsum("hft,hft->ht", vt, vr)
    out[:, _SYY] = np.einsum("hft,hft->ht", vr, vr)
    out[:, _S1R] = np.einsum("f,hft->ht", pos, hr)
    out[:, _S1T] = np.einsum("f,hft->ht", pos, ht)
    out[:, _S0R] = hr.sum(axis=1)
    out[:, _S0T] = ht.sum(axis=1)
    if valid is None:
        out[:, _N] = m
        out[:, _BAD] = 0
    else:
        good = valid.sum(axis=1)
        out[:, _N] = good
        out[:, _BAD] = m - good
    return out


def _classify_hops(classes: ClassesLike, modulus_kpa: np.ndarray, flag: np.ndarray,
                   previous: np.ndarray) -> np.ndarray:
    """Classes ``(k, rows, cols)`` of k hops in order, each held against the one before.

    ``SoftnessClasses.classify_hops`` does it in one call; other classes are called hop by hop.
    """
    many = getattr(classes, "classify_hops", None)
    if many is not None:
        return np.asarray(many(modulus_kpa, flag, previous=previous), dtype=np.int8)
    out = np.empty(modulus_kpa.shape, dtype=np.int8)
    for i in range(out.shape[0]):
        out[i] = classes.classify(modulus_kpa[i], flag[i], previous=previous)
        previous = out[i]
    return out


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


class _ToothTable:
    """Normalised tooth protrusion against force ratio, from the 2D sensor model.

    The rigid cylinder does not deform; the compliant annulus is compressed by
    the share of the load it carries divided by its own stiffness, so at a given
    load the protrusion of the rigid part is proportional to the compliant
    reaction. Normalised by its largest value (lam -> 0): 1 = softest tissue,
    0 = a stiff object that loads only the rigid part.
    """

    def __init__(self, area_ratio: float, flexibility: float) -> None:
        lam = np.concatenate(([0.0], np.logspace(-4, 4, 241)))
        sol = solve_sensor(lam, area_ratio, max(flexibility, 0.0))
        order = np.argsort(sol.force_ratio)
        self._ratio = sol.force_ratio[order]
        comp = sol.compliant_reaction[order]
        self._protrusion = comp / comp.max()

    def __call__(self, ratio: np.ndarray) -> np.ndarray:
        return np.clip(np.interp(ratio, self._ratio, self._protrusion), 0.0, 1.0)

