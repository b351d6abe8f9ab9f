"""What the library keeps about one log, read from the log itself.

Everything here comes from the file: its ``palpate.recording`` and device
metadata, its summary, the embedded calibration, and its events (markers,
recorded alert edges, and the ``session`` event in which the recording
commands write ``--trial``, ``--operator`` and ``--note``). The library is an
index of this; the log stays the data of record.
"""

from __future__ import annotations

import hashlib
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from devices.log import CALIBRATION_ATTACHMENT
from feedback.calibration_check import CalibrationFacts

SENSOR_EVENTS = ("calibration", "recalibrate")  # warnings about the sensor, indexed with their text

SESSION_EVENT = "session"  # the event kind carrying trial, operator and note
SESSION_FIELDS = ("trial", "operator", "note")


@dataclass(frozen=True)
class IndexedEvent:
    """A marker or a recorded alert edge, as the library lists it."""

    kind: str  # "marker" or "alert"
    time_s: float | None
    text: str
    alert: str | None = None  # the alert's kind, for an alert
    active: bool | None = None  # raised (True) or cleared (False), for an alert


@dataclass(frozen=True)
class LogEntry:
    path: str
    started_utc: str
    start_unix_ns: int | None
    duration_s: float
    frames: int
    device_id: str
    rows: int
    cols: int
    sample_rate_hz: float
    calibration_sha256: str | None
    calibration_created: str | None
    source: str
    complete: bool
    intact: bool
    lost_frames: int
    size_bytes: int
    mtime_ns: int
    metadata: dict[str, str] = field(default_factory=dict)  # trial, operator, note from the log
    events: tuple[IndexedEvent, ...] = ()
    # what the embedded calibration says of itself and where it came from (CalibrationFacts.as_dict, "file")
    calibration_detail: dict = field(default_factory=dict)
    health: dict = field(default_factory=dict)  # the log's closing ``health`` event (app/sensor_watch.py)


def alert_event(data: dict) -> tuple[str, bool]:
    """(kind, raised) of a recorded ``alert`` event: ``state`` raised/cleared, or ``active`` in
    logs written before alert states had names."""
    kind = str(data.get("alert") or "unknown")
    if "state" in data:
        return kind, data["state"] == "raised"
    return kind, bool(data.get("active", True))


def session_event_data(trial: str | None, operator: str | None, note: str | None) -> dict[str, str]:
    """The fields of the ``session`` event a recording command writes (only those given)."""
    given = {"trial": trial, "operator": operator, "note": note}
    return {k: " ".join(str(v).split()) if k != "note" else str(v).strip()
            for k, v in given.items() if v is not None and str(v).strip()}


def read_log_entry(path: str | os.PathLike[str]) -> LogEntry:
    """Open a log and read what the library indexes; FileFormatError (one line) if it is no log."""
    from devices.log import open_recording

    p = Path(path).absolute()
    st = os.stat(p)
    with open_recording(p) as rec:
        info = rec.info
        meta = rec.recording_meta
        cal = rec.attachments.get(CALIBRATION_ATTACHMENT)
        sha, created = (None, None) if cal is None else (
            hashlib.sha256(cal.data).hexdigest(), _calibration_created(cal.data))
        detail = {} if cal is None else {**CalibrationFacts.of(bytes(cal.data)).as_dict(),
                                         "file": rec.files_meta.get(CALIBRATION_ATTACHMENT) or None}
        events: list[IndexedEvent] = []
        metadata: dict[str, str] = {}
        health: dict = {}
        for e in rec.events:
            if e.kind == "marker":
                events.append(IndexedEvent("marker", _finite(e.time_s), e.text))
            elif e.kind == "alert":
                kind, raised = alert_event(e.data)
                events.append(IndexedEvent("alert", _finite(e.data.get("t_s", e.time_s)), e.text, alert=kind,
                                           active=raised))
            elif e.kind in SENSOR_EVENTS:
                events.append(IndexedEvent(e.kind, _finite(e.data.get("t_s", e.time_s)), e.text))
            elif e.kind == "health" and isinstance(e.data, dict):
                health = dict(e.data)
            elif e.kind == SESSION_EVENT:
                metadata.update({k: str(e.data[k]) for k in SESSION_FIELDS
                                 if isinstance(e.data.get(k), str)})
        if detail and not detail["file"]:  # a writer that records no palpate.files (simulate) says it here
            detail["file"] = health.get("calibration_file") or None
        start_ns = meta.get("start_unix_ns", "")
        intact, lost = log_losses(rec)
        return LogEntry(
            path=str(p), started_utc=meta.get("started_utc", ""),
            start_unix_ns=int(start_ns) if start_ns.isdigit() else None,
            duration_s=float(rec.duration_s), frames=int(rec.frames),
            device_id=info.device_id, rows=info.rows, cols=info.cols,
            sample_rate_hz=float(info.sample_rate_hz),
            calibration_sha256=sha, calibration_created=created,
            source=meta.get("source", ""), complete=bool(rec.complete),
            intact=intact, lost_frames=lost, size_bytes=int(st.st_size),
            mtime_ns=int(st.st_mtime_ns), metadata=metadata, events=tuple(events),
            calibration_detail=detail, health=health)


def log_losses(rec) -> tuple[bool, int]:
    """``(intact, lost_frames)`` of an open log as the library and studies count them: frames
    missing from the stream (gaps) plus frames written but no longer readable (damage)."""
    check = rec.integrity()
    return (check.intact and rec.missing_frames == 0,
            int(rec.missing_frames) + int(check.lost_frames))


def _calibration_created(data: bytes) -> str | None:
    try:
        created = tomllib.loads(data.decode("utf-8")).get("created")
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    return str(created) if created is not None else None


def _finite(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if v == v and abs(v) != float("inf") else None
