"""Helpers shared by the log commands (record, info, analyze, export)."""

from __future__ import annotations

import os
import sys
import time
from typing import TextIO

from app.commands._common import finite_arg

duration_arg = finite_arg(0.0, lo_open=True, what="s")


class Progress:
    """A one-line progress bar on stderr, only when stderr is a terminal (at most 10 updates/s)."""

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._on = self._stream.isatty()
        self._label = label
        self._width = width
        self._last = 0.0

    def __call__(self, fraction: float) -> None:
        if not self._on:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and fraction < 1.0:
            return
        self._last = now
        fraction = min(max(fraction, 0.0), 1.0)
        filled = int(round(fraction * self._width))
        bar = "#" * filled + "-" * (self._width - filled)
        self._stream.write(f"\r{self._label} [{bar}] {fraction * 100:5.1f}%")
        self._stream.flush()

    def done(self) -> None:
        if self._on:
            self._stream.write("\r" + " " * (len(self._label) + self._width + 12) + "\r")
            self._stream.flush()


def metadata_args(p) -> None:
    """--trial, --operator, --note: free-text metadata of a log (the recording commands, library add)."""
    p.add_argument("--trial", default=None, metavar="T", help="trial (study) the log belongs to")
    p.add_argument("--operator", default=None, metavar="NAME", help="who operated")
    p.add_argument("--note", default=None, metavar="TEXT", help="a free-text note")


def expand_logs(paths: list[str]) -> list[str]:
    """Log paths as given, with each directory replaced by the *.mcap files under it (sorted)."""
    from pathlib import Path

    out = []
    for text in paths:
        p = Path(text)
        if p.is_dir():
            out.extend(str(f) for f in sorted(p.rglob("*.mcap")) if f.is_file())
        else:
            out.append(text)
    return out


MCAP_MAGIC = b"\x89MCAP"


def check_not_the_log(out: str, log: str, flag: str) -> None:
    """Refuse an output path that is the recording itself (or a link to it), or any other recording."""
    from devices.errors import InvalidValueError

    try:
        same = os.path.samefile(out, log)
    except OSError:
        same = False
    if same:
        raise InvalidValueError(f"{flag} {out}: is the recording {log} itself; name another file")
    try:
        with open(out, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError:
        return
    if head == MCAP_MAGIC:
        raise InvalidValueError(f"{flag} {out}: is a recording; Palpate does not write over one: "
                                "name another file")


def open_log(path: str):
    """Open a recording; every failure is a one-line FileFormatError naming the file."""
    from devices.log import open_recording

    return open_recording(path)


class AlertEvents:
    """Runs the pipeline on the frames a log gets and writes every alert edge it makes as an event.

    ``write_event(kind, text, **data)`` is ``LogWriter.write_event`` or
    ``Recorder.log_event``; each edge is written right after the block that
    made it, at that block's newest frame, and carries its own ``t_s``
    (docs/recording.md). ``watch`` (``app.sensor_watch.SensorWatch``, or None) keeps the sensor's
    health over the log and its warnings: ``close()`` ends the log with its ``health`` event.
    """

    def __init__(self, pipeline, write_event, watch=None) -> None:
        self.pipeline = pipeline
        self._write = write_event
        self.raised = 0
        self.cleared = 0
        self.watch = watch
        if watch is not None:
            watch.start_recording()

    def block(self, block) -> None:
        self._edges(self.pipeline.process(block))

    def state(self, state, reason: str = "") -> None:
        """The source's state: a stall or a loss raises sensor_lost (stopped is not told: the log just ends)."""
        if state.value != "stopped":
            m = self.pipeline.set_source_state(state, self.pipeline.t_s_at(time.monotonic()), reason)
            self._edges([] if m is None else [m])

    def opened(self, info) -> list[str]:
        """The calibration checked against the device: each warning written as a ``calibration`` event."""
        from app.sensor_watch import CALIBRATION_EVENT

        new = [] if self.watch is None else self.watch.opened(info)
        for text in new:
            self._write(CALIBRATION_EVENT, text)
        return new

    def close(self) -> None:
        """The log's last event: the sensor's health over it."""
        from app.sensor_watch import HEALTH_EVENT, health_text

        if self.watch is not None:
            data = self.watch.record(self.pipeline)
            self._write(HEALTH_EVENT, health_text(data), at_newest_frame=True, **data)

    def _edges(self, maps) -> None:
        for m in maps:
            for edge in m.edges:
                self._write("alert", edge.message, at_newest_frame=True, **edge.event_data())
                if edge.active:
                    self.raised += 1
                else:
                    self.cleared += 1
        if self.watch is not None:
            for kind, text, data in self.watch.maps(self.pipeline, maps):
                self._write(kind, text, at_newest_frame=True, **data)


def damage_text(log: str, check) -> str:
    """One line: what a damaged or torn log lost (``info`` says where)."""
    more = "" if check.lost_frames_exact else " or more"
    state = "is damaged" if check.closed else "was not closed (recovered)"
    return (f"{log} {state}: {check.lost_frames}{more} frames lost, {check.damaged_chunks} damaged "
            f"chunks, {check.lost_bytes} bytes unreadable (`palpate info {log}` says where)")
