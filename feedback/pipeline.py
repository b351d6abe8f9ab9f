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
   (with hysteresis); tooth protrusion from the sensor model; and the
   pressure contrast (``feedback.pressure_contrast``): each taxel's total force
   over what uniform tissue would give there, which senses what lies below the
   surface the ratio reads.
6. Alerts (``feedback.alerts``: every registered kind) and cue decisions per hop.
   Times are ``t_s``, seconds from the stream's first frame (``StreamClock``);
   each map also carries the device's own time.

A force-only device (one film per taxel) runs steps 1, 4 and 6: forces, contact
and the force alerts; its one film stands in for both channels of the signal
stage, and the ratio's readings (step 5) are skipped: every taxel is
``Flag.FORCE_ONLY``, with no ratio, modulus or class.

Answers do not depend on how the stream is cut into blocks: frames wait until
their hop (counted in frames) is complete, hop sums of integer counts are exact
in float64, the reconstruction carries its state from hop to hop, and a tare
takes effect at a hop boundary. The hops a block completes are mapped together
(one curve inversion), then classified and alerted, only the hysteresis hop by hop.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from devices.errors import InvalidValueError
from devices.types import FrameBlock, SourceState
from feedback.alerts import AlertContext, AlertMonitor, AlertSettings, AlertUpdate, HopInputs
from feedback.blas_threads import OneBlasThread
from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.cues import CueDecider, tones_for
from feedback.device_config import DeviceConfig, load_device_config
from feedback.force_window import ClosedHops, ForceWindow
from feedback.health import HealthMonitor
from feedback.map_readings import HopReadings, ReadingStage
from feedback.model import ToothTable
from feedback.pipeline_settings import ClassesLike, CurveLike, PipelineSettings
from feedback.pressure_contrast import ContrastReference, contrast_reference_for, pressure_contrast
from feedback.stream_clock import StreamClock
from feedback.thickness import ThicknessTracker
from feedback.types import NO_CLASS, Flag, TactileMap, Tone

_STIFFER = int(Flag.STIFFER_THAN_MEASURABLE)
_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower

__all__ = ["SATURATED_COUNT", "Pipeline", "PipelineSettings"]

SATURATED_COUNT = 32767  # |count| at or above this is clipped by the ADC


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
            curve = load_calibration()
        if classes is None:
            classes = load_classes()
        self.curve = curve
        self.classes = classes
        self.settings = settings or PipelineSettings()
        self.alerts = AlertMonitor(self.settings.alerts)  # its context (hop, pitch) is set by reset
        self.cue_decider = CueDecider(self.settings.cues)
        self._state = SourceState.STREAMING
        self.latest: TactileMap | None = None
        self._one_blas_thread = OneBlasThread()  # its products are small: see feedback/blas_threads.py
        self.reset(device)

    # ------------------------------------------------------------------ state

    @property
    def hop_frames(self) -> int:
        return self._window.hop_frames

    @property
    def window_frames(self) -> int:
        return self._window.window_frames

    @property
    def source_state(self) -> SourceState:
        return self._state

    def reset(self, device: DeviceConfig | None = None) -> None:
        """Forget all history: a new stream, or a new device (shape) when ``device`` is given."""
        if device is not None:
            self.file_device = device  # as the device file says; self.device may be equilibrated
            self._use_device(device)
            self._readings = ReadingStage(
                self.curve, ToothTable(device.area_ratio, float(self.curve.flexibility)),
                ThicknessTracker(device.nominal_thickness_mm, device.thickness_sd_mm, device.gap_sd_mm), self.settings,
                (device.rows, device.cols))
            self.alerts.set_context(self._alert_context(device))
            self.health = HealthMonitor(device.rows, device.cols, device.info.films,
                                        self.hop_frames / device.sample_rate_hz, self.settings.health)
            self._contrast_reference = contrast_reference_for(device, self.curve.contrast_pattern)
        else:
            self._window.reset()
        shape = (self.device.rows, self.device.cols)
        self._shape = shape
        self._frames = 0
        self._no_drift: np.ndarray | None = None
        self._readings.reset()
        self.health.reset()
        self._hop_index = 0
        self._class = np.full(shape, NO_CLASS, dtype=np.int8)
        self._clock = StreamClock()
        self._newest = (0.0, 0.0, 0.0)  # (host s, t_s, device s) of the newest frame
        self._checked_info = None
        self.device_mismatch: str | None = None  # what the frames declare unlike the device file
        self.alerts.reset()
        self.cue_decider.reset()
        self.latest = None

    @property
    def contrast_reference(self) -> ContrastReference:
        """The pressure contrast's reference: the calibration's uniform pattern, or the rim fitted each hop."""
        return self._contrast_reference

    def _alert_context(self, device: DeviceConfig) -> AlertContext:
        hardest = int(self.classes.hardest)
        lo, hi = self.curve.modulus_range_kpa
        return AlertContext(hop_s=self.hop_frames / device.sample_rate_hz, pitch_mm=device.info.pitch_mm,
                            hardest_class=hardest, hardest_name=self.classes.names[hardest],
                            modulus_range_kpa=(float(lo), float(hi)))

    def set_alert_settings(self, settings: AlertSettings) -> None:
        """New alert thresholds, effective from the next hop (an active alert clears by the new ones)."""
        self.alerts.configure(settings)
        self.settings = dataclasses.replace(self.settings, alerts=settings)

    def set_time_origin(self, device_time_s: float, seekable: bool = False) -> None:
        """``t_s = 0`` at this device time (a log's first frame); ``seekable``: frames may jump back (replay)."""
        self._clock.reset(device_time_s, seekable)

    def _use_device(self, device: DeviceConfig, note: str | None = None) -> None:
        """Convert with ``device`` from the next frame on (a fresh signal stage)."""
        self.device = device
        self.equilibration_note = note  # None, or one line: applied to this device, or why not
        self._window = ForceWindow(device, self.settings)
        # a taxel's hop-mean total force, its noise: the film's counts rms over the hop's frames, in N
        self._force_noise_n = (device.noise_counts_rms[1] * device.newtons_per_count[..., -1]
                               / np.sqrt(self._window.hop_frames))

    def _equilibrate_for(self, info) -> None:
        """Apply the calibration's equilibration if it was measured on this device (instance and shape)."""
        eq = self.curve.equilibration
        if eq is None or self.file_device.force_only:  # an equilibration is of a two-film sensor's films
            return
        want = eq.applies_to(info)
        if want != (self.device is not self.file_device):
            self._use_device(eq.equilibrated(self.file_device) if want else self.file_device, eq.describe(info))
        elif self.equilibration_note is None:
            self.equilibration_note = eq.describe(info)

    def tare(self) -> None:
        """Zero every taxel at the next hop boundary (take it with the jaw open and still)."""
        self._window.tare()

    @property
    def equilibrated(self) -> bool:
        """Whether the calibration's equilibration is applied to the frames (they come from its device)."""
        return self.device is not self.file_device

    @property
    def tares(self) -> tuple[int, int]:
        """(tares, those that re-read the ADC offsets) since the stream began: the sensor's zeroings."""
        return self._window.tares, self._window.offset_tares

    def set_overforce_threshold(self, on_n: float) -> None:
        """Raise the overforce alert (and its cue) at ``on_n`` N of grasp force from the next hop on."""
        limit = self.settings.alerts.of("overforce").with_limit(on_n)
        self.set_alert_settings(self.settings.alerts.replace(overforce=limit))

    def set_source_state(self, state: SourceState, t_s: float, reason: str = "") -> TactileMap | None:
        """Tell the pipeline what the source is doing; returns a "no data" map unless it streams.

        Stalled or disconnected raises the sensor-lost alert; connecting shows
        "no data" without raising it (a lost sensor stays lost); stopped clears
        every alert, silently.

        ``t_s`` is on the clock of the maps (``TactileMap.t_s``, seconds from the
        stream's first frame); ``t_s_at(time.monotonic())`` extrapolates it from the last block.
        Call it again on every poll while the source is lost: the sensor-lost cue
        repeats. Back to streaming, the window starts afresh (no reading for one
        window, and no reading held over the gap) and the next map clears the
        sensor-lost alert.
        """
        if not isinstance(state, SourceState):
            raise InvalidValueError(f"state must be a SourceState, got {state!r}")
        t_s = float(t_s)
        dev = self._newest[2] + (t_s - self._newest[1])
        was_live = self._state.is_live
        self._state = state
        if state.is_live:
            if not was_live:
                self._window.restart()
                self._readings.end_held()
            return None
        if state in (SourceState.STALLED, SourceState.DISCONNECTED):
            upd = self.alerts.set_sensor_lost(True, t_s, dev, reason or state.value)
            cues = self.cue_decider.update(t_s, upd.active, upd.edges)
        elif state is SourceState.STOPPED:  # stopped on purpose: nothing to warn about
            upd = self.alerts.clear_all(t_s, dev, reason or "source stopped")
            self.cue_decider.reset()
            cues = ()
        else:  # connecting: no data yet, and a lost sensor stays lost until it streams
            upd = AlertUpdate(self.alerts.active, ())
            cues = self.cue_decider.update(t_s, upd.active, ())
        self.latest = self._empty_map(t_s, dev, upd, cues)
        return self.latest

    def t_s_at(self, host_time_s: float) -> float:
        """A host time (``time.monotonic()``) on the maps' clock (``t_s``), extrapolated from the last block."""
        host, t_s, _dev = self._newest
        return t_s + (float(host_time_s) - host)

    # ---------------------------------------------------------------- stream

    def process(self, block: FrameBlock | np.ndarray) -> list[TactileMap]:
        """Feed consecutive frames; returns the maps of the hops completed inside this block.

        ``block`` is a ``FrameBlock`` of this device, or raw counts ``(n, rows, cols, 2)``
        (integers; floats are rounded, NaN marks a bad sample), whose frame
        times are then counted from the first frame at the device rate. BLAS runs on one
        thread meanwhile (``feedback.blas_threads``).
        """
        with self._one_blas_thread:
            return self._process(block)

    def _process(self, block: FrameBlock | np.ndarray) -> list[TactileMap]:
        counts, times_s, valid = self._unpack(block)
        if counts.shape[0] == 0:
            return []
        self._frames += counts.shape[0]
        gaps = block.jaw_gap_mm if isinstance(block, FrameBlock) else None
        hops = self._window.push(counts, times_s, valid, gaps)
        if hops is None:
            return []
        maps = self._maps(hops)
        self.latest = maps[-1]
        return maps

    def _unpack(self, block) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Counts ``(n, taxels, 2)`` (integers, or rounded floats), frame times ``(n, 2)`` (t_s, device s), validity (None: all valid).

        A force-only device's one film is handed in as both channels (a view: no copy)."""
        rows, cols, films = self.device.rows, self.device.cols, self.device.info.films
        if isinstance(block, FrameBlock):
            self.device.check_block(block)
            if block.info != self._checked_info:
                self._checked_info = block.info
                self.device_mismatch = self.device.mismatch(block.info)
                self._equilibrate_for(block.info)
            raw = block.counts
            device_s = block.device_time_us.astype(np.float64) * 1e-6
            host_s = block.host_time_s
        else:
            raw = np.asarray(block)
            if raw.ndim != 4 or raw.shape[1:] != (rows, cols, films):
                raise InvalidValueError(
                    f"frames of shape {raw.shape} do not match device {self.device.info.device_id} "
                    f"(n, {rows}, {cols}, {films})"
                )
            if not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
                raise InvalidValueError(f"frame counts must be numbers, got dtype {raw.dtype}")
            device_s = (self._frames + np.arange(raw.shape[0])) / self.device.sample_rate_hz
            host_s = None  # no host times: the device clock is the only one
        n = raw.shape[0]
        t_s = self._clock.map(device_s, host_s, 1.0 / self.device.sample_rate_hz)
        times_s = np.stack([t_s, device_s], axis=1)  # both clocks, carried to each hop's end
        if n:
            self._newest = (float(host_s[-1]) if host_s is not None else float(t_s[-1]),
                            float(t_s[-1]), float(device_s[-1]))
        flat = raw.reshape(n, rows * cols, films)
        if films == 1:
            flat = np.broadcast_to(flat, (n, rows * cols, 2))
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
        # as the device lays them out (a view of the block's int16 counts): the signal stage converts
        # them a few hops at a time, while they are in the cache
        return flat, times_s, ok

    # ------------------------------------------------------------------- maps

    def _maps(self, hops: ClosedHops) -> list[TactileMap]:
        """Maps of closed hops: one inversion for all, classes and alerts vectorised over them."""
        st = self.settings
        k = len(hops.times_s)
        shape = (k, *self._shape)
        # readings, held readings and why a taxel has none (a force-only device has none to read)
        rd = self._readings.read(hops) if not self.device.force_only else _force_only_readings(shape)
        ratio, ratio_se, modulus, lo, hi, tooth, flag = (rd.ratio, rd.ratio_se, rd.modulus, rd.lo, rd.hi,
                                                         rd.tooth, rd.flag)
        extrapolated, held, held_age, thickness, apparent = (rd.extrapolated, rd.held, rd.held_age_s, rd.thickness,
                                                             rd.apparent)
        contact = hops.contact
        live = self._state.is_live
        rigid_n = np.where(hops.latched | self.device.force_only, np.nan, hops.forces[:, 0])
        total_n = np.where(hops.latched, np.nan, hops.forces[:, 1])
        health = self.health.update(hops.d3_counts2, hops.mean_counts, self.hop_frames, ratio,
                                    (flag == _OK) & ~held, total_n, contact, hops.drift_unfollowed)
        grasp_n = hops.grasp_n
        faulty = health.fault != 0
        if faulty.any():  # masked: no reading, no force, no class, out of the grasp and every alert's counts
            shown = np.where(hops.latched, 32767.0 * self.device.newtons_per_count[..., -1],
                             np.maximum(hops.forces[:, 1], 0.0))
            grasp_n = np.maximum(grasp_n - np.where(faulty, shown, 0.0).sum(axis=(1, 2)), 0.0)
            flag = np.where(faulty, np.int8(Flag.SENSOR_FAULT), flag)
            ratio, ratio_se, modulus, lo, hi, tooth, rigid_n, total_n = (
                np.where(faulty, np.nan, a) for a in (ratio, ratio_se, modulus, lo, hi, tooth, rigid_n, total_n))
            contact, held, apparent = (np.where(faulty, False, a) for a in (contact, held, apparent))
        r2 = np.where(np.isfinite(hops.r2) & (not self.device.force_only), hops.r2, np.nan)
        amplitude = np.where(np.isfinite(hops.amplitude_n), hops.amplitude_n, np.nan)
        invalid = hops.invalid.copy()
        surface = np.where(flag == _STIFFER, np.inf, modulus)  # what the ratio reads (held readings too)
        measured_mm = np.array([t.mm if t is not None and t.measured else np.nan for t in thickness]) \
            if thickness is not None and len(thickness) == k else None
        pc = pressure_contrast(self._contrast_reference, total_n, contact, self._force_noise_n, surface, measured_mm)
        contrast, contrast_se = pc.contrast, pc.contrast_se
        fault, fault_films, offsets = health.fault, health.films, health.offset_counts
        drift = self._drift_offsets(hops.drift_offset_counts, k)
        if faulty.any():  # a masked taxel is in no contrast either
            contrast, contrast_se = (np.where(faulty, np.nan, a) for a in (contrast, contrast_se))
        for a in (ratio, ratio_se, modulus, lo, hi, tooth, flag, contact, rigid_n, total_n, r2,
                  amplitude, invalid, extrapolated, held, held_age, apparent, contrast, contrast_se, fault,
                  fault_films, offsets, drift):
            a.flags.writeable = False
        tones = tones_for(st.cues, modulus, flag, contact, grasp_n, live)
        if (flag == _OK).any() or (self._class != NO_CLASS).any():
            klass = np.asarray(self.classes.classify_hops(modulus, flag, previous=self._class), dtype=np.int8)
        else:  # nothing to classify and nothing to hold
            klass = np.full(shape, NO_CLASS, dtype=np.int8)
        klass.flags.writeable = False
        self._class = klass[-1]
        t_s, device_s = hops.times_s[:, 0], hops.times_s[:, 1]
        if live:
            back = ()
            if self.alerts.sensor_lost:  # streaming again: the first map says so
                back = self.alerts.set_sensor_lost(False, float(t_s[0]), float(device_s[0])).edges
            updates = self.alerts.update(HopInputs(t_s, device_s, grasp_n, total_n, contact, modulus, lo,
                                                   flag, klass, contrast, contrast_se, fault))
            if back:
                updates[0] = AlertUpdate(updates[0].active, back + updates[0].edges)
        else:
            # frames still queued from before the loss: they must not raise force or
            # inclusion alerts again once set_source_state declared them unknown
            updates = [AlertUpdate(self.alerts.active, ())] * k
        # one dict of every field per hop (TactileMap.of_fields: 28 fields through __init__ cost more
        # than the rest of a hop's map)
        common = {"info": self.device.info, "live": live, "source_state": self._state}
        names = ("t_s", "device_time_s", "grasp_force_n", "tone", "rigid_force_n", "total_force_n", "force_ratio",
                 "force_ratio_se", "modulus_kpa", "modulus_lo_kpa", "modulus_hi_kpa", "class_index", "flag",
                 "contact", "quality_r2", "amplitude_n", "tooth_protrusion", "invalid", "extrapolated",
                 "thickness", "held", "held_age_s", "apparent", "pressure_contrast", "pressure_contrast_se",
                 "sensor_fault", "sensor_fault_films", "offset_counts", "drift_offset_counts")
        columns = (t_s.tolist(), device_s.tolist(), grasp_n.tolist(), tones, rigid_n, total_n, ratio,
                   ratio_se, modulus, lo, hi, klass, flag, contact, r2, amplitude, tooth, invalid, extrapolated,
                   thickness, held, held_age, apparent, contrast, contrast_se, fault, fault_films, offsets, drift)
        decide = self.cue_decider.update
        maps = []
        hop_index = self._hop_index
        for row, upd in zip(zip(*columns, strict=True), updates, strict=True):
            fields = dict(zip(names, row, strict=True))
            fields.update(common)
            hop_index += 1
            fields["hop_index"] = hop_index
            fields["alerts"] = upd.active
            fields["edges"] = upd.edges
            fields["cues"] = decide(row[0], upd.active, upd.edges)
            maps.append(TactileMap.of_fields(fields))
        self._hop_index = hop_index
        return maps

    def _drift_offsets(self, per_hop: np.ndarray | None, k: int) -> np.ndarray:
        """The drift offsets applied per hop ``(k, films, rows, cols)`` counts (zeros, shared, while none is)."""
        films = self.device.info.films
        if per_hop is None:
            if self._no_drift is None or self._no_drift.shape[0] < k:
                self._no_drift = np.zeros((max(k, 40), films, *self._shape))
            return self._no_drift[:k]
        return per_hop[:, 2 - films:].reshape(k, films, *self._shape)

    def _empty_map(self, t_s: float, device_time_s: float, upd: AlertUpdate, cues) -> TactileMap:
        shape = self._shape
        nan = _ro(np.full(shape, np.nan))
        return TactileMap(
            info=self.device.info,
            t_s=t_s,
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
            device_time_s=device_time_s,
            pressure_contrast=nan,
            pressure_contrast_se=nan,
        )


def _force_only_readings(shape: tuple[int, ...]) -> HopReadings:
    """What a force-only device's hops read: no ratio, modulus or interval, every taxel ``Flag.FORCE_ONLY``."""
    nan = np.full(shape, np.nan)
    return HopReadings(nan, nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy(),
                       np.full(shape, int(Flag.FORCE_ONLY), np.int8), np.zeros(shape, bool), np.zeros(shape, bool),
                       nan.copy(), [None] * shape[0], np.zeros(shape, bool))


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a
