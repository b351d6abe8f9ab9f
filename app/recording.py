"""A session's log: what its source, pipeline and settings become in a recording, decided once.

Qt-free. The window, ``record`` and ``stream``-like loops all record through
``SessionRecording`` (made by ``start_recording``), which the ``Session`` feeds:

- every block the session reads, before the pipeline sees it;
- the source's state changes (``state`` events, their reason as text) and STATUS
  packets (``status`` events with ``code`` and ``device_time_us``);
- the tool poses of its pose source, if any (``/palpate/poses``, devices/log/poses.py);
- every alert edge the pipeline makes (``alert`` events at the newest frame, with
  their own ``t_s``), markers, and setting changes (``setting`` events; every
  setting's value at the start);
- after an earlier recording of the same session, where that one ended and the
  frames between that were not recorded (a ``recording`` event);
- at the end, the link counters over the recording (not since the source opened).

The log embeds the device file and calibration the session's pipeline reads with
(``sim.pipeline_files.PipelineFiles``), byte for byte, and where they came from
(``palpate.files``). The closed log goes into the library; a library that cannot
take it costs a warning, never the log.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from devices.log import FILES_METADATA, Recorder, default_recording_path
from devices.types import SourceStats


def start_recording(session, files, *, path: str | Path | None = None, record_dir: Path | None = None,
                    label: str = "", source_name: str = "", index=None,
                    session_data: dict[str, str] | None = None,
                    open_at_first_frame: bool = False) -> SessionRecording:
    """A started recording of ``session`` with ``files`` embedded (``PipelineFiles``).

    ``path`` None: a dated file in ``record_dir`` (None: the user's data directory).
    ``index(path) -> warning | None`` adds the closed log to the library (None: not indexed).
    ``session_data`` (trial, operator, note) is the log's ``session`` event.
    ``open_at_first_frame``: the file is made when the first frame arrives, not now (``record``:
    no frame, no log; the events before it are written first), even if the device is known.
    """
    label = label or session.label or "palpate"
    if path is None:
        path = default_recording_path(label, record_dir)
    rec = Recorder(path, label=label, source_name=source_name or label,
                   attachments=files.attachments(), metadata={FILES_METADATA: files.metadata()})
    rec.start(info=None if open_at_first_frame else session.info)
    recording = SessionRecording(rec, lambda: session.source.stats, index)
    if session_data:
        from app.library.entry import SESSION_EVENT
        rec.log_event(SESSION_EVENT, "session metadata", **session_data)
    return recording


class SessionRecording:
    """A ``Recorder`` fed by a ``Session`` (see the module docstring)."""

    def __init__(self, rec: Recorder, link_stats=None, index=None) -> None:
        self.rec = rec
        self.path = rec.path
        self.library_warning: str | None = None  # after stop: why the log is not in the library
        self._index = index
        # the source's counters (a callable), read at start and stop: the log's summary holds what
        # the link lost while it recorded, not zeros beside frames with gaps
        self._link_stats = link_stats
        self._stats_at_start = link_stats() if link_stats is not None else None

    @property
    def error(self) -> str | None:
        return self.rec.error

    @property
    def frames(self) -> int:
        return self.rec.frames

    @property
    def duration_s(self) -> float:
        return self.rec.duration_s

    def write(self, block) -> None:
        if self.rec.error:
            raise OSError(self.rec.error)
        self.rec.submit(block)

    def poses(self, poses: list, source: str) -> None:
        """Tool poses from the session's pose source, on the log's poses channel."""
        self.rec.submit_poses(poses, source)

    def event(self, kind: str, text: str, **data: Any) -> None:
        """Another event of the session (``pose_source``: its pose source went silent or came back; a warning
        about the sensor, its health at the end: app/sensor_watch.py)."""
        self.rec.log_event(kind, text, **data)

    def marker(self, text: str, **data: Any) -> None:
        """A marker with the user's text (``t_s``: at that time from the first frame, else now)."""
        self.rec.log_event("marker", text, **data)

    def alert(self, alert) -> None:
        """An alert edge, at the time the pipeline made it."""
        self.rec.log_event("alert", alert.message, at_newest_frame=True, **alert.event_data())

    def setting(self, key: str, value: Any, text: str) -> None:
        """A setting changed while recording (what the maps after it were made with)."""
        self.rec.log_event("setting", text, key=key, value=value)

    def continues(self, previous: dict) -> None:
        """This recording follows another of the same session: where it ended and what was not
        recorded between (``recording`` event: previous_log, gap_s, frames_not_recorded, ...)."""
        self.rec.log_event("recording", f"continues {previous['previous_log']} after "
                           f"{previous['gap_s']:g} s not recorded ({previous['frames_not_recorded']} "
                           "frames)", **previous)

    def source_log(self, changes, statuses) -> None:
        """The source's state changes and STATUS packets since the last call."""
        for change in changes:
            self.rec.log_event("state", change.reason or change.state.value, state=change.state.value)
        for status in statuses:
            self.rec.log_event("status", status.text, code=int(status.code),
                               device_time_us=int(status.device_time_us))

    def stats_over_recording(self) -> SourceStats | None:
        if self._link_stats is None:
            return None
        now, then = self._link_stats(), self._stats_at_start
        return SourceStats(*(getattr(now, f.name) - getattr(then, f.name) for f in fields(SourceStats)))

    def stop(self, reason: str = "stopped"):
        """Close the log (summary with the link's counters over the recording), then index it."""
        result = self.rec.stop(reason=reason, stats=self.stats_over_recording())
        if result.created and self._index is not None:  # the log is closed and safe first
            self.library_warning = self._index(result.path)
        return result
