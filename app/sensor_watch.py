"""What a session tells about its sensor: the calibration it reads with, gains that moved, its history.

Qt-free; run by ``app.session.Session`` (so the window, ``record`` and ``stream``
alike). On the first pipeline for a device it checks the calibration against it
(``feedback.calibration_check``: made for this device id, not older than the device
file's ``[calibration] max_age_days``); on each batch of maps it asks for
recalibration once per taxel whose film gain moved beyond the calibration's stated
uncertainty, and tells once per taxel's film when its drift compensation's offset
reaches ``DRIFT_EVENT_COUNTS`` (a ``drift_offset`` event); over a recording it
keeps each taxel's health, each film's drift and the offsets applied
(``feedback.health_log.HealthLog``) and ends the log with a ``health`` event: what
the library's device history reads (docs/library.md, "Devices").
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

from devices.types import FILM_NAMES
from feedback.calibration_check import (
    CalibrationFacts,
    opening_warnings,
    recalibration_requests,
    recalibration_text,
)
from feedback.health import TaxelFault
from feedback.health_log import HealthLog

HEALTH_EVENT = "health"  # the log's closing record of its sensor (docs/recording.md)
CALIBRATION_EVENT = "calibration"  # a warning about the calibration, when the source opened
RECALIBRATE_EVENT = "recalibrate"  # a taxel's gain moved beyond the calibration's uncertainty
DRIFT_EVENT = "drift_offset"  # a film's drift compensation reached DRIFT_EVENT_COUNTS
# twice the compensation's dead band on the total film (8 mN, 53 counts): a drift that size, uncompensated,
# would read as a contact (20 mN) 2.6 s after the jaw opens
DRIFT_EVENT_COUNTS = 100.0
_GAIN = int(TaxelFault.GAIN)


class SensorWatch:
    """The checks and the record of one session's sensor (module docstring); not thread-safe."""

    def __init__(self, files=None) -> None:
        self.files = files  # sim.pipeline_files.PipelineFiles, or None (nothing to check against)
        self.facts = None if files is None else CalibrationFacts.of(files.calibration.data)
        self.warnings: list[str] = []  # every one-line warning so far, oldest first
        self.recalibrations: list[dict] = []  # every taxel that asked, with when
        self._checked: str | None = None  # the device id the calibration was checked against
        self._asked: set[str] = set()
        self._drift_told: set[tuple[str, str]] = set()  # (taxel, film) whose drift_offset event was written
        self._log: HealthLog | None = None
        self._recording = False

    def opened(self, info, measured_at: _dt.datetime | None = None) -> list[str]:
        """The calibration checked against the device ``info`` (once per device id): new warnings.

        ``measured_at``: when the frames were measured (a log's start); now for a live source."""
        if self.facts is None or info.device_id == self._checked:
            return []
        self._checked = info.device_id
        at = measured_at or _dt.datetime.now(_dt.UTC)
        new = opening_warnings(self.facts, self.files.calibration.name, info.device_id,
                               self.files.device_config.calibration_max_age_days, at)
        self.warnings.extend(new)
        return new

    def maps(self, pipeline, maps) -> list[tuple[str, str, dict]]:
        """Keep the maps' health; the events they raise (recalibration requests, drift offsets reached), as
        (event kind, one line, event data)."""
        if self._recording and maps and self._log is None:
            info = maps[0].info
            self._log = HealthLog(info.rows, info.cols, info.films)
        if self._log is not None:
            for m in maps:
                self._log.add(m)
        last = maps[-1] if maps else None
        return self._drift_events(last) + self._recalibrations(pipeline, last)

    def _drift_events(self, last) -> list[tuple[str, str, dict]]:
        """A ``drift_offset`` event for the films whose applied offset reached ``DRIFT_EVENT_COUNTS`` (once each)."""
        comp = None if last is None else last.drift_offset_counts
        if comp is None or not (abs(comp) >= DRIFT_EVENT_COUNTS).any():
            return []
        names = FILM_NAMES[comp.shape[0]]
        fresh = [{"taxel": f"r{r}c{c}", "film": names[f], "offset_counts": round(float(comp[f, r, c]), 1)}
                 for f, r, c in np.argwhere(abs(comp) >= DRIFT_EVENT_COUNTS).tolist()
                 if (f"r{r}c{c}", names[f]) not in self._drift_told]
        if not fresh:
            return []
        self._drift_told.update((q["taxel"], q["film"]) for q in fresh)
        named = ", ".join(f"{q['taxel']} {q['film']} film {q['offset_counts']:+g}" for q in fresh)
        text = f"drift compensated: {named} counts (offset beyond {DRIFT_EVENT_COUNTS:g} counts)"
        return [(DRIFT_EVENT, text, {"t_s": round(float(last.t_s), 3), "taxels": fresh,
                                     "size_counts": DRIFT_EVENT_COUNTS})]

    def _recalibrations(self, pipeline, last) -> list[tuple[str, str, dict]]:
        if last is None or last.sensor_fault is None or not (last.sensor_fault == _GAIN).any():
            return []
        gain_sd = self._gain_sd(pipeline)
        fresh = [q for q in recalibration_requests(last.sensor_fault, last.sensor_fault_films,
                                                   pipeline.health.gain_departure(), gain_sd)
                 if q["taxel"] not in self._asked]
        if not fresh:
            return []
        self._asked.update(q["taxel"] for q in fresh)
        text = recalibration_text(fresh, gain_sd)
        self.warnings.append(text)
        data = {"t_s": round(float(last.t_s), 3), "taxels": fresh, "gain_sd": gain_sd}
        self.recalibrations.append(data)
        return [(RECALIBRATE_EVENT, text, data)]

    @staticmethod
    def _gain_sd(pipeline) -> float | None:
        eq = pipeline.curve.equilibration
        return float(eq.gain_sd) if eq is not None and pipeline.equilibrated else None

    def start_recording(self) -> None:
        """Keep the health of the maps from now (a recording's span) until ``record``."""
        self._recording, self._log = True, None

    def record(self, pipeline) -> dict:
        """The ``health`` event's data for the recording now ending (docs/recording.md)."""
        out: dict = {"calibration": None if self.facts is None else self.facts.as_dict(),
                     "calibration_file": None if self.files is None else self.files.calibration.origin,
                     "warnings": list(self.warnings), "recalibrations": list(self.recalibrations)}
        out.update(sensor_summary(self._log, pipeline))
        self._recording, self._log = False, None
        return out


def sensor_summary(log: HealthLog | None, pipeline) -> dict:
    """The sensor over a stream: tares, the equilibration applied, each film's drift, the taxels masked.

    What a log's ``health`` event holds (beside the calibration and the warnings) and what a study
    reports per session (``sensor``), from the pipeline that read it and its maps' ``HealthLog``."""
    out: dict = {}
    if pipeline is not None:
        tares, offset_tares = pipeline.tares
        out.update(tares=tares, offset_tares=offset_tares, equilibration=pipeline.equilibration_note)
    if log is not None and log.maps:
        s = log.summary()
        out.update(maps=s["maps"], drift_counts_per_min=s["drift_by_film"],
                   masked={t["name"]: "/".join(t["faults"]) for t in s["taxels_at_fault"]},
                   drift_compensated={t["name"]: {f: v["largest_counts"] for f, v in t["films"].items()
                                                  if v["largest_counts"]} for t in s["drift_compensated"]})
    return out


def health_text(data: dict) -> str:
    """The ``health`` event's text: one line of the drift and the zeroings."""
    drift = data.get("drift_counts_per_min") or {}
    parts = [f"{film} drift up to {d['max_counts_per_min']:g} counts/min at {d['taxel']}"
             for film, d in drift.items() if d is not None]
    if "tares" in data:
        parts.append(f"{data['tares']} tares ({data['offset_tares']} re-read the offsets)")
    if data.get("masked"):
        parts.append(f"{len(data['masked'])} taxels masked")
    if data.get("drift_compensated"):
        parts.append(f"drift compensated on {', '.join(data['drift_compensated'])}")
    return "sensor health: " + ("; ".join(parts) if parts else "nothing tracked")


def measured_at(source) -> _dt.datetime | None:
    """When a source's frames were measured: a replayed log's start; None (now) for a live source."""
    from sim.replay import ReplaySource

    return source.recording.started_at if isinstance(source, ReplaySource) else None

