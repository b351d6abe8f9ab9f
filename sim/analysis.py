"""Offline analysis of a recording: the feedback pipeline run over a log, in bounded memory.

``pipeline_for_recording`` builds the pipeline from the device file and the
calibration embedded in the log (the shipped defaults when a log has none);
``LogAnalysis`` reduces the pipeline's maps to what ``palpate analyze`` reports:
per taxel the median modulus and its class, the alert edges and frame
statistics. Feeding it the blocks of a ``ReplaySource`` gives the same answer
as feeding it the log directly: the pipeline does not depend on how the stream
is cut, and replay delivers the recorded frames unchanged. The windows are
streamed: what a median needs of each map goes into ``sim.columns.Columns``
(a block in memory, the rest in a temporary file), so the memory an analysis
takes does not grow with the log's length.
"""

from __future__ import annotations

import datetime as _dt
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from devices.errors import InvalidValueError
from devices.log import Recording, open_recording
from devices.log.format import GapCounter
from devices.types import FrameBlock
from feedback.calibration_check import CalibrationFacts, opening_warnings
from feedback.equilibration import Equilibration, film_time_constants
from feedback.health_log import HealthLog
from feedback.pipeline import SATURATED_COUNT
from feedback.types import NO_CLASS, Flag, TactileMap
from sim.columns import Columns
from sim.pipeline_files import PipelineFiles
from sim.pose_readings import poses_section


def pipeline_for_recording(rec: Recording, calibration: tuple[str, bytes] | None = None):
    """A fresh ``Pipeline`` for this log's device; returns ``(pipeline, sources)``.

    ``calibration`` ``(name, TOML bytes)`` replaces the log's own (a study re-run
    with a new calibration). ``sources`` says where the device file and the
    calibration came from (``"embedded"``, ``"default"``, or the given name).
    """
    files = PipelineFiles.of_log(rec, calibration)
    return files.pipeline(), files.sources


class LogAnalysis:
    """Accumulates frames and maps; ``result()`` is the ``palpate analyze --json`` body.

    ``keep_alerts`` False (a study task): the alert edges are kept only as ``alert_marks``, (t_s, kind,
    raised) each, and ``result()["alerts"]`` is None. An edge as a dict (what ``analyze`` prints) holds
    about 2.3 kB, 60 MB for 10 hours of repeated grasps over a tumour (43 edges a minute); a mark about a
    tenth of it."""

    def __init__(self, pipeline, keep_alerts: bool = True) -> None:
        self.pipeline = pipeline
        self.keep_alerts = keep_alerts
        self.alert_marks: list[tuple[float | None, str, bool]] = []
        self.classes = pipeline.classes
        dev = pipeline.device
        self.rows, self.cols = dev.rows, dev.cols
        self.frames = 0
        shape = (self.rows, self.cols)
        self._moduli = Columns(shape)  # per map: modulus, +-inf for out of range, NaN none
        self._lo = Columns(shape)
        self._hi = Columns(shape)
        self._contrast = Columns(shape)  # per map with a reference: pressure contrast and its error
        self._contrast_se = Columns(shape)
        self._contact = np.zeros((self.rows, self.cols), np.int64)
        self._jaw_maps = 0  # maps with the jaw on tissue, and per taxel those in which it carried load
        self._loaded = np.zeros((self.rows, self.cols), np.int64)
        self._read = np.zeros((self.rows, self.cols), np.int64)  # in-range readings, of which extrapolated:
        self._extrapolated = np.zeros((self.rows, self.cols), np.int64)
        self._apparent = np.zeros((self.rows, self.cols), np.int64)  # of those, at a contrast edge
        self.maps = 0
        self.alerts: list[dict[str, Any]] = []
        self.saturated = 0
        self.force_only = dev.force_only
        films = dev.info.films
        self.counts_min = np.full(films, np.iinfo(np.int16).max, np.int64)
        self.counts_max = np.full(films, np.iinfo(np.int16).min, np.int64)
        self.max_grasp_force_n = 0.0
        self._peak_n = np.full((self.rows, self.cols), np.nan)  # each taxel's largest force, N
        self._at_peak = None  # (t_s, contact area, centre of pressure) of the map of the largest grasp force
        self.max_contact_area_mm2 = 0.0
        self._thickness_read = Columns((1,), dtype=np.float64)  # the thickness of every map that read
        self._thickness_last = None
        self.health = HealthLog(self.rows, self.cols, films)
        # (t_s, taxels read, grasp force N) per map, for the poses section: in Columns (24 bytes a map,
        # spilled to a file), not a list of tuples (about 110 bytes a map: 160 MB for 10 hours)
        self._windows = Columns((3,), dtype=np.float64)

    def feed(self, block: FrameBlock) -> list[TactileMap]:
        """Run the pipeline on the next block and keep what the report needs."""
        c = block.counts
        if len(block):
            self.frames += len(block)
            self.saturated += int(np.count_nonzero(np.abs(c.astype(np.int32)) >= SATURATED_COUNT))
            flat = c.reshape(-1, c.shape[-1])
            np.minimum(self.counts_min, flat.min(axis=0), out=self.counts_min)
            np.maximum(self.counts_max, flat.max(axis=0), out=self.counts_max)
        maps = self.pipeline.process(block)
        for m in maps:
            self._add_map(m)
        return maps

    def _add_map(self, m: TactileMap) -> None:
        self.maps += 1
        flag = np.asarray(m.flag)
        # a held reading repeats an earlier window's: the report counts each window once
        fresh = ~np.asarray(m.held, dtype=bool) if m.held is not None else np.ones(flag.shape, bool)
        values = np.where(fresh, m.modulus_or_bound_kpa(), np.nan)
        self._moduli.append(values)
        ok = (flag == Flag.OK) & fresh
        contact = np.asarray(m.contact, dtype=bool)
        if contact.any():  # the jaw holds tissue: which taxels it loads
            self._jaw_maps += 1
            self._loaded += contact | (flag == Flag.LIGHT_LOAD) | ~fresh
        if m.thickness is not None:
            self._thickness_last = m.thickness
            if ok.any():
                self._thickness_read.append(m.thickness.mm)
        self._lo.append(np.where(ok, m.modulus_lo_kpa, np.nan))
        self._hi.append(np.where(ok, m.modulus_hi_kpa, np.nan))
        self._contact += np.asarray(m.contact, dtype=bool)
        pc = m.pressure_contrast
        if pc is not None and np.isfinite(pc).any():
            self._contrast.append(np.asarray(pc, np.float32))
            self._contrast_se.append(np.asarray(m.pressure_contrast_se, np.float32))
        self._read += ok
        if m.extrapolated is not None:
            self._extrapolated += ok & np.asarray(m.extrapolated, dtype=bool)
        if m.apparent is not None:
            self._apparent += ok & np.asarray(m.apparent, dtype=bool)
        if m.live:
            np.fmax(self._peak_n, m.total_force_n, out=self._peak_n)
            self.max_contact_area_mm2 = max(self.max_contact_area_mm2, m.contact_area_mm2)
        if np.isfinite(m.grasp_force_n):
            if m.grasp_force_n > self.max_grasp_force_n or self._at_peak is None:
                self._at_peak = (m.t_s, m.contact_area_mm2, m.centre_of_pressure_mm)
            self.max_grasp_force_n = max(self.max_grasp_force_n, float(m.grasp_force_n))
        if m.edges:
            self.alert_marks.extend((_num(a.t_s), a.kind, a.active) for a in m.edges)
            if self.keep_alerts:
                self.alerts.extend(a.as_dict() for a in m.edges)
        self.health.add(m)
        # the taxels that read in this window, as the per-taxel ``readings`` count them
        read = int(np.count_nonzero(contact if self.force_only else ~np.isnan(values)))
        self._windows.append((m.t_s, read, m.grasp_force_n))

    def result(self) -> dict[str, Any]:
        shape = (self.rows, self.cols)
        if self._moduli.rows:
            readings = self._moduli.count_not_nan()
            median = self._moduli.nanmedian()
            lo = self._lo.nanmedian()
            hi = self._hi.nanmedian()
        else:
            readings = np.zeros(shape, np.int64)
            median = lo = hi = np.full(shape, np.nan)
        contrast = contrast_se = np.full(shape, np.nan)
        if self._contrast.rows:
            contrast = self._contrast.nanmedian()
            contrast_se = self._contrast_se.nanmedian()
        flag = np.full(shape, Flag.NO_READING, dtype=np.int8)
        flag[np.isfinite(median)] = Flag.OK
        flag[median == -np.inf] = Flag.SOFTER_THAN_MEASURABLE
        flag[median == np.inf] = Flag.STIFFER_THAN_MEASURABLE
        # never read, but loaded in most maps while the jaw held tissue: touched, too lightly to read
        flag[(readings == 0) & (2 * self._loaded > self._jaw_maps) & (self._jaw_maps > 0)] = Flag.LIGHT_LOAD
        flag[self.health.masked_most()] = Flag.SENSOR_FAULT  # masked most of the log: its readings are not its tissue's
        modulus = np.where(flag == Flag.OK, median, np.nan)
        modulus = modulus.astype(np.float64)
        klass = self.classes.classify(modulus, flag)
        taxels = []
        for r in range(self.rows):
            for c in range(self.cols):
                k = int(klass[r, c])
                if self.force_only:  # forces and contact only: the sensor reads no stiffness
                    taxels.append({
                        "row": r, "col": c, "flag": Flag.FORCE_ONLY.text,
                        "peak_force_n": _num(self._peak_n[r, c]),
                        "contact_fraction": (float(self._contact[r, c]) / self.maps) if self.maps else 0.0,
                        "pressure_contrast": _num(contrast[r, c]),
                        "pressure_contrast_se": _num(contrast_se[r, c]),
                        "health": self.health.taxel(r, c),
                    })
                    continue
                taxels.append({
                    "row": r, "col": c,
                    "modulus_kpa": _num(modulus[r, c]),
                    "lo_kpa": _num(lo[r, c]) if flag[r, c] == Flag.OK else None,
                    "hi_kpa": _num(hi[r, c]) if flag[r, c] == Flag.OK else None,
                    "class": None if k == NO_CLASS else self.classes.names[k],
                    "class_index": k,
                    "flag": Flag(int(flag[r, c])).text,
                    "readings": int(readings[r, c]),
                    # most of its readings lay beyond the calibration's samples (interval widened)
                    "extrapolated": bool(flag[r, c] == Flag.OK and 2 * self._extrapolated[r, c] > self._read[r, c]),
                    # most of its readings lay at a contrast edge: a mixture of what is under it, its
                    # interval spanning its neighbours' readings
                    "apparent": bool(flag[r, c] == Flag.OK and 2 * self._apparent[r, c] > self._read[r, c]),
                    "contact_fraction": (float(self._contact[r, c]) / self.maps) if self.maps else 0.0,
                    # of the maps with the jaw on tissue, those in which this taxel carried load
                    "loaded_fraction": (float(self._loaded[r, c]) / self._jaw_maps) if self._jaw_maps else 0.0,
                    # the median over the maps in contact of its total force over uniform tissue's there
                    # (feedback/pressure_contrast.py), and of its relative standard error
                    "pressure_contrast": _num(contrast[r, c]),
                    "pressure_contrast_se": _num(contrast_se[r, c]),
                    # its sensor health over the log (feedback/health.py): state at the end, faults seen
                    "health": self.health.taxel(r, c),
                })
        peak_r, peak_c = (np.unravel_index(int(np.nanargmax(self._peak_n)), shape)
                          if np.isfinite(self._peak_n).any() else (None, None))
        at_peak = self._at_peak or (None, float("nan"), (float("nan"), float("nan")))
        force = {
            "max_grasp_force_n": self.max_grasp_force_n,
            "max_contact_area_mm2": self.max_contact_area_mm2,
            "peak_taxel_force_n": None if peak_r is None else _num(self._peak_n[peak_r, peak_c]),
            "peak_taxel": None if peak_r is None else [int(peak_r), int(peak_c)],
            # at the largest grasp force: when, the area in contact, and where the force was centred
            "at_max_grasp": {"t_s": _num(at_peak[0]) if at_peak[0] is not None else None,
                             "contact_area_mm2": _num(at_peak[1]),
                             "centre_of_pressure_mm": [_num(at_peak[2][0]), _num(at_peak[2][1])]},
        }
        return {
            "maps": self.maps,
            "force_only": self.force_only,
            "measures": "force only" if self.force_only else "force and stiffness",
            "force": force,
            "thickness": None if self.force_only else self._thickness_summary(),
            "thickness_law": None if self.force_only else self.pipeline.curve.thickness_law.as_dict(),
            "taxels": taxels,
            "health": self.health.summary(),
            "alerts": list(self.alerts) if self.keep_alerts else None,
            "frame_stats": {
                "frames": self.frames,
                "saturated_samples": self.saturated,
                "counts_min": self.counts_min.tolist() if self.frames else None,
                "counts_max": self.counts_max.tolist() if self.frames else None,
                "max_grasp_force_n": self.max_grasp_force_n,
                "hop_frames": int(self.pipeline.hop_frames),
                "window_frames": int(self.pipeline.window_frames),
            },
        }


    @property
    def windows(self) -> list[tuple[float, int, float]]:
        """(t_s, taxels read, grasp force N) of every map, in order (made when asked: a log with poses)."""
        t, n, f = (self._windows.column(j) for j in range(3))
        return list(zip(t.tolist(), n.astype(np.int64).tolist(), f.tolist(), strict=True))

    def _thickness_summary(self) -> dict | None:
        """The thickness the readings were inverted with: median over the maps that read, and how known."""
        last = self._thickness_last
        if last is None:
            return None
        out = last.as_dict()
        if self._thickness_read.rows:
            out["mm"] = float(self._thickness_read.nanmedian()[0])
            out["text"] = type(last)(out["mm"], last.sd_mm, last.measured).describe()
        return out


def analyze_recording(rec: Recording, progress: Callable[[float], None] | None = None
                      ) -> dict[str, Any]:
    """Run the pipeline over the whole log; the ``palpate analyze --json`` document.

    ``frames`` are the frames analysed; ``lost_frames`` those written but not
    readable (``Recording.integrity``); ``gaps`` and ``missing_frames`` are
    counted on the timeline of the frames analysed, so a damaged chunk shows
    as a gap where its frames would have been.
    """
    check = rec.integrity()
    files = PipelineFiles.of_log(rec)
    pipeline, sources = files.pipeline(), files.sources
    analysis = LogAnalysis(pipeline)
    gaps = GapCounter(rec.info.sample_rate_hz)
    duration = max(rec.duration_s, 1e-9)
    for block, t_s in rec.blocks():
        analysis.feed(block)
        gaps.feed(t_s)
        if progress is not None:
            progress(min(float(t_s[-1]) / duration, 1.0))
    out = analysis.result()
    track = rec.poses
    out["poses"] = poses_section(track, analysis.windows, out) if len(track) else None
    return {"path": str(rec.path), "complete": rec.complete, "intact": check.intact,
            "duration_s": rec.duration_s, "frames": analysis.frames,
            "lost_frames": check.lost_frames, "lost_frames_exact": check.lost_frames_exact,
            "damaged_chunks": check.damaged_chunks,
            "losses": [x.as_dict() for x in check.losses], "unknown": check.unknown,
            "rows": rec.info.rows, "cols": rec.info.cols, **sources,
            "calibration_warnings": calibration_warnings(files, rec),
            **out, "gaps": gaps.count, "missing_frames": gaps.missing_frames}


def calibration_warnings(files: PipelineFiles, rec: Recording) -> list[str]:
    """One line per reason the calibration a log is read with may not fit the sensor that made it: made for
    another device id, or older at the recording's start than its device file's ``max_age_days``."""
    started = rec.started_at
    cal = files.calibration
    if cal.embedded_in is None:
        name = cal.name
    else:  # not the log's file name: the same log copied or imported again says the same
        name = f"{Path(cal.path).name} (embedded in the log)" if cal.path else "embedded in the log"
    return opening_warnings(CalibrationFacts.of(cal.data), name,
                            rec.info.device_id,
                            files.device_config.calibration_max_age_days if started is not None else None,
                            started or _dt.datetime.now(_dt.UTC))


def _num(x: float) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


class _quiet:
    """Silence numpy's all-NaN-slice warnings inside a block."""

    def __enter__(self):
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)
        return self

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


# ----------------------------------------------------------------------------- calibration


def _windows(path, equilibration=None, with_hops: bool = False):
    """Every map of a recording run through the pipeline (its own device file; this equilibration),
    and with ``with_hops`` the hops in one window."""
    with open_recording(path) as rec:
        pipeline, _ = pipeline_for_recording(rec)
        pipeline.curve = pipeline.curve.with_equilibration(equilibration)
        pipeline.reset(pipeline.file_device)
        maps = []
        for block, _t in rec.blocks():
            maps.extend(pipeline.process(block))
    return (maps, pipeline.window_frames // pipeline.hop_frames) if with_hops else maps


def measure_force_ratio(path, equilibration=None) -> tuple[float, float, int]:
    """A sample recording's force ratio: (median over taxels of each taxel's median window ratio,
    the spread of those per-taxel medians (sd), windows read). Raises if nothing was read."""
    maps = _windows(path, equilibration)
    ratio = np.stack([np.where(np.asarray(m.contact), m.force_ratio, np.nan) for m in maps]) if maps else None
    if ratio is None or not np.isfinite(ratio).any():
        raise InvalidValueError(f"{path}: no window passed the reading gate: no force ratio to measure")
    with np.errstate(all="ignore"), _quiet():
        per_taxel = np.nanmedian(ratio, axis=0)
    per_taxel = per_taxel[np.isfinite(per_taxel)]
    return float(np.median(per_taxel)), float(np.std(per_taxel)), int(np.isfinite(ratio).any(axis=(1, 2)).sum())


def measure_uniform_forces(path, equilibration=None):
    """A uniform sheet's recording: each taxel's share of the grasp ``(rows, cols)`` (the median over the
    hops with every taxel in contact and the grasp at least half its peak), the sheet's thickness and
    modulus as the pipeline read them there (medians: the jaw gap's thickness, the force ratio's
    modulus), the hops it took, and the device file it was read with; what ``feedback.uniform_pattern``
    is made of. Raises if no hop had the whole face on the sheet, or the thickness or modulus was not
    read."""
    with open_recording(path) as rec:
        device = PipelineFiles.of_log(rec).device_config
    maps = _windows(path, equilibration)
    share, thickness, modulus = [], [], []
    peak = max((m.grasp_force_n for m in maps if np.isfinite(m.grasp_force_n)), default=0.0)
    for m in maps:
        force = np.asarray(m.total_force_n, float)
        if (np.asarray(m.contact).all() and np.isfinite(force).all() and (force > 0).all()
                and m.grasp_force_n >= 0.5 * peak > 0):
            share.append(force / force.sum())
            if m.thickness is not None and m.thickness.measured:
                thickness.append(m.thickness.mm)
            read = np.asarray(m.modulus_kpa, float)
            modulus.extend(read[np.isfinite(read) & (read > 0)].tolist())
    if not share:
        raise InvalidValueError(f"{path}: no hop had every taxel on the sheet: not a uniform sheet under the "
                                "whole jaw")
    if not thickness or not modulus:
        what = "thickness (no jaw gap)" if not thickness else "modulus (no force-ratio reading)"
        raise InvalidValueError(f"{path}: the sheet's {what} was not read: a uniform pattern is looked up by both")
    return (np.median(np.stack(share), axis=0), float(np.median(thickness)), float(np.median(modulus)),
            len(share), device)


EQUILIBRATION_STRETCH_S = 0.5  # the means a film's decay is fitted on: whole periods of a 2, 4, 10 ... Hz vibration


def measure_equilibration(path):
    """Per-taxel film gains and time constants from a uniform-load recording (``feedback.equilibration``).

    Gains from the pipeline's windows; time constants from the decay of each film's
    output while the load is held: the means over stretches of
    ``EQUILIBRATION_STRETCH_S`` after the stretch where the jaw's total film peaks
    (the close), while it stays above a fifth of that peak. The recording must be
    one close and a hold of at least 2.5 s (``palpate simulate --hold``), from a
    settled amplifier.
    """
    maps, hops_per_window = _windows(path, None, with_hops=True)
    ratio = np.stack([m.force_ratio for m in maps])
    amp = np.stack([m.amplitude_n for m in maps])
    with open_recording(path) as rec:
        device_id = rec.info.device_id
        per = max(1, int(round(EQUILIBRATION_STRETCH_S * rec.info.sample_rate_hz)))
        counts = np.concatenate([b.counts for b, _t in rec.blocks()]).astype(np.float64)
    eq = Equilibration.from_windows(ratio, amp, source=Path(path).name, device_id=device_id,
                                    hops_per_window=hops_per_window)
    k = counts.shape[0] // per
    means = counts[:k * per].reshape(k, per, *counts.shape[1:]).mean(axis=1)  # (k, rows, cols, 2)
    jaw = means[..., 1].sum(axis=(1, 2))
    peak = int(np.argmax(jaw))
    held = np.arange(peak + 1, k)
    held = held[jaw[held] > 0.2 * jaw[peak]]
    if held.size and np.any(np.diff(held) != 1):
        held = held[:np.flatnonzero(np.diff(held) != 1)[0] + 1]
    try:
        tau, tau_sd = film_time_constants(means[held], (held + 0.5) * EQUILIBRATION_STRETCH_S)
    except InvalidValueError as exc:
        raise InvalidValueError(f"{path}: {exc} (record one close and a hold of at least 2.5 s)") from None
    return eq.with_time_constants(tau, tau_sd)
