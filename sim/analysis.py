"""Offline analysis of a recording: the feedback pipeline run over a log.

``pipeline_for_recording`` builds the pipeline from the device file and the
calibration embedded in the log (the shipped defaults when a log has none);
``LogAnalysis`` reduces the pipeline's maps to what ``palpate analyze`` reports:
per taxel the median modulus and its class, the alert edges and frame
statistics. Feeding it the blocks of a ``ReplaySource`` gives the same answer
as feeding it the log directly: the pipeline does not depend on how the stream
is cut, and replay delivers the recorded frames unchanged.
"""

from __future__ import annotations

import copy
import os
import tempfile
import tomllib
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, Recording, open_recording
from devices.log.format import GapCounter
from devices.types import FrameBlock
from feedback.calibration import load_calibration
from feedback.device_config import load_device_config, parse_device_config
from feedback.equilibration import Equilibration
from feedback.pipeline import SATURATED_COUNT, Pipeline
from feedback.types import NO_CLASS, Flag, TactileMap


def pipeline_for_recording(rec: Recording, calibration: tuple[str, bytes] | None = None):
    """A fresh ``Pipeline`` for this log's device; returns ``(pipeline, sources)``.

    ``calibration`` ``(name, TOML bytes)`` replaces the log's own (a study re-run
    with a new calibration). ``sources`` says where the device file and the
    calibration came from (``"embedded"``, ``"default"``, or the given name).
    """
    assert rec.info is not None
    dev_att = rec.attachments.get(DEVICE_ATTACHMENT)
    where = f"{rec.path} (embedded {DEVICE_ATTACHMENT})"
    if dev_att is not None:
        try:
            device = parse_device_config(tomllib.loads(dev_att.data.decode("utf-8")), where)
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise FileFormatError(f"{where}: not a TOML device file ({exc})") from None
        device_source = "embedded"
    else:
        device = load_device_config()
        device_source = "default"
    if (device.rows, device.cols) != (rec.info.rows, rec.info.cols) or \
            device.sample_rate_hz != rec.info.sample_rate_hz:
        if dev_att is not None:
            raise FileFormatError(
                f"{where}: describes a {device.rows}x{device.cols} array at {device.sample_rate_hz:g} Hz "
                f"but the frames are {rec.info.rows}x{rec.info.cols} at {rec.info.sample_rate_hz:g} Hz")
        raise FileFormatError(
            f"{rec.path}: has no device file and the shipped default is {device.rows}x{device.cols} "
            f"at {device.sample_rate_hz:g} Hz, not {rec.info.rows}x{rec.info.cols} at "
            f"{rec.info.sample_rate_hz:g} Hz")
    cal_att = rec.attachments.get(CALIBRATION_ATTACHMENT)
    if calibration is not None:
        curve = calibration_from_bytes(calibration[1], calibration[0])
        cal_source = calibration[0]
    elif cal_att is not None:
        curve = calibration_from_bytes(cal_att.data, f"{rec.path} (embedded {CALIBRATION_ATTACHMENT})")
        cal_source = "embedded"
    else:
        curve = load_calibration()
        cal_source = "default"
    return Pipeline(device=device, curve=curve), {"device_file": device_source,
                                                  "calibration": cal_source}


def calibration_from_bytes(data: bytes, where: str):
    """A ``CalibratedCurve`` from a calibration file's bytes; errors name ``where``."""
    # load_calibration reads a path: hand it the bytes through a private temp file
    fd, tmp = tempfile.mkstemp(suffix=".toml", prefix="palpate-cal-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            return load_calibration(tmp)
        except (ValueError, OSError) as exc:
            raise FileFormatError(str(exc).replace(tmp, where)) from None
    finally:
        Path(tmp).unlink(missing_ok=True)


class LogAnalysis:
    """Accumulates frames and maps; ``result()`` is the ``palpate analyze --json`` body."""

    def __init__(self, pipeline) -> None:
        self.pipeline = pipeline
        self.classes = pipeline.classes
        dev = pipeline.device
        self.rows, self.cols = dev.rows, dev.cols
        self.frames = 0
        self._moduli: list[np.ndarray] = []  # per map: modulus, +-inf for out of range, NaN none
        self._lo: list[np.ndarray] = []
        self._hi: list[np.ndarray] = []
        self._contact = np.zeros((self.rows, self.cols), np.int64)
        self.maps = 0
        self.alerts: list[dict[str, Any]] = []
        self.saturated = 0
        self.counts_min = np.full(2, np.iinfo(np.int16).max, np.int64)
        self.counts_max = np.full(2, np.iinfo(np.int16).min, np.int64)
        self.max_grasp_force_n = 0.0

    def feed(self, block: FrameBlock) -> list[TactileMap]:
        """Run the pipeline on the next block and keep what the report needs."""
        c = block.counts
        if len(block):
            self.frames += len(block)
            self.saturated += int(np.count_nonzero(np.abs(c.astype(np.int32)) >= SATURATED_COUNT))
            flat = c.reshape(-1, 2)
            np.minimum(self.counts_min, flat.min(axis=0), out=self.counts_min)
            np.maximum(self.counts_max, flat.max(axis=0), out=self.counts_max)
        maps = self.pipeline.process(block)
        for m in maps:
            self._add_map(m)
        return maps

    def _add_map(self, m: TactileMap) -> None:
        self.maps += 1
        flag = np.asarray(m.flag)
        # float32: an hour of windows at the 25 ms hop (144 000 x taxels x 3) is about 220 MB
        self._moduli.append(m.modulus_or_bound_kpa().astype(np.float32))
        ok = flag == Flag.OK
        self._lo.append(np.where(ok, m.modulus_lo_kpa, np.nan).astype(np.float32))
        self._hi.append(np.where(ok, m.modulus_hi_kpa, np.nan).astype(np.float32))
        self._contact += np.asarray(m.contact, dtype=bool)
        if np.isfinite(m.grasp_force_n):
            self.max_grasp_force_n = max(self.max_grasp_force_n, float(m.grasp_force_n))
        self.alerts.extend(a.as_dict() for a in m.edges)

    def result(self) -> dict[str, Any]:
        shape = (self.rows, self.cols)
        if self._moduli:
            stack = np.stack(self._moduli)
            readings = np.count_nonzero(~np.isnan(stack), axis=0)
            with np.errstate(invalid="ignore"), _quiet():
                median = np.nanmedian(stack, axis=0)
                lo = np.nanmedian(np.stack(self._lo), axis=0)
                hi = np.nanmedian(np.stack(self._hi), axis=0)
        else:
            readings = np.zeros(shape, np.int64)
            median = lo = hi = np.full(shape, np.nan)
        flag = np.full(shape, Flag.NO_READING, dtype=np.int8)
        flag[np.isfinite(median)] = Flag.OK
        flag[median == -np.inf] = Flag.SOFTER_THAN_MEASURABLE
        flag[median == np.inf] = Flag.STIFFER_THAN_MEASURABLE
        modulus = np.where(flag == Flag.OK, median, np.nan)
        modulus = modulus.astype(np.float64)
        klass = self.classes.classify(modulus, flag)
        taxels = []
        for r in range(self.rows):
            for c in range(self.cols):
                k = int(klass[r, c])
                taxels.append({
                    "row": r, "col": c,
                    "modulus_kpa": _num(modulus[r, c]),
                    "lo_kpa": _num(lo[r, c]) if flag[r, c] == Flag.OK else None,
                    "hi_kpa": _num(hi[r, c]) if flag[r, c] == Flag.OK else None,
                    "class": None if k == NO_CLASS else self.classes.names[k],
                    "class_index": k,
                    "flag": Flag(int(flag[r, c])).text,
                    "readings": int(readings[r, c]),
                    "contact_fraction": (float(self._contact[r, c]) / self.maps) if self.maps else 0.0,
                })
        return {
            "maps": self.maps,
            "taxels": taxels,
            "alerts": list(self.alerts),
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


def analyze_recording(rec: Recording, progress: Callable[[float], None] | None = None
                      ) -> dict[str, Any]:
    """Run the pipeline over the whole log; the ``palpate analyze --json`` document.

    ``frames`` are the frames analysed; ``lost_frames`` those written but not
    readable (``Recording.integrity``); ``gaps`` and ``missing_frames`` are
    counted on the timeline of the frames analysed, so a damaged chunk shows
    as a gap where its frames would have been.
    """
    check = rec.integrity()
    pipeline, sources = pipeline_for_recording(rec)
    analysis = LogAnalysis(pipeline)
    gaps = GapCounter(rec.info.sample_rate_hz)
    duration = max(rec.duration_s, 1e-9)
    for block, t_s in rec.blocks():
        analysis.feed(block)
        gaps.feed(t_s)
        if progress is not None:
            progress(min(float(t_s[-1]) / duration, 1.0))
    out = analysis.result()
    return {"path": str(rec.path), "complete": rec.complete, "intact": check.intact,
            "duration_s": rec.duration_s, "frames": analysis.frames,
            "lost_frames": check.lost_frames, "lost_frames_exact": check.lost_frames_exact,
            "damaged_chunks": check.damaged_chunks,
            "losses": [x.as_dict() for x in check.losses], "unknown": check.unknown,
            "rows": rec.info.rows, "cols": rec.info.cols, **sources,
            **out, "gaps": gaps.count, "missing_frames": gaps.missing_frames}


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


def _windows(path, equilibration=None):
    """Every map of a recording run through the pipeline (its own device file; this equilibration)."""
    with open_recording(path) as rec:
        pipeline, _ = pipeline_for_recording(rec)
        curve = copy.copy(pipeline.curve)
        curve.equilibration = equilibration
        pipeline.curve = curve
        pipeline.reset(pipeline.file_device)
        maps = []
        for block, _t in rec.blocks():
            maps.extend(pipeline.process(block))
    return maps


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


def measure_equilibration(path):
    """Per-taxel film gains from a uniform-load recording (``feedback.equilibration``)."""
    maps = _windows(path, None)
    ratio = np.stack([m.force_ratio for m in maps])
    amp = np.stack([m.amplitude_n for m in maps])
    return Equilibration.from_windows(ratio, amp, source=Path(path).name)
