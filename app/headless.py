"""``record`` and ``stream``: a ``Session`` run without a window, one loop for both.

``run_headless`` polls the session until the duration (seconds from the first
frame's arrival) is reached, the source ends by itself (the end of a log), the
caller's ``stop`` event is set (a signal: ``_common.stop_writing_on_signal``),
or something fails (the source gives up, a recording or publication stops, or
nothing arrives for ``Session.no_frames_alarm_s``). Then ``session.stop(reason)``:
the source stops first, what it had delivered runs through the same path, and
the log closes. What the commands' flags add are options of the loop: markers at
set times and typed on standard input, a replayed log's markers published as the
replay passes them, state lines on stderr.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from devices.types import SourceState

POLL_S = 0.05


@dataclass
class HeadlessOptions:
    duration_s: float | None = None  # from the first frame's arrival; None: until the end or a signal
    scheduled_markers: list[tuple[float, str]] = field(default_factory=list)  # (s from the first frame, text)
    typed_markers: queue.SimpleQueue | None = None  # lines to add as markers when they arrive
    replayed_markers: list = field(default_factory=list)  # a replayed log's marker events, oldest first
    on_state: Callable[[SourceState, str], None] | None = None  # each state the source enters
    on_warning: Callable[[str], None] | None = None  # once per warning (the pipeline refused the device)
    on_sensor_warning: Callable[[str], None] | None = None  # each warning about the sensor (its calibration)
    describe: str = ""  # what the source is, for errors (``--source``'s spec)


@dataclass
class HeadlessEnd:
    """How a run ended: ``reason`` (also the log's stop reason), ``error`` one line or None."""

    reason: str
    error: str | None = None
    markers_not_reached: list[tuple[float, str]] = field(default_factory=list)
    elapsed_s: float = 0.0  # from the first frame's arrival to the stop (0 if none arrived)


def open_session(spec: str, device_file, calibration, *, label: str | None = None, **options):
    """(backend, opened, session) for a headless command's ``--source`` read with ``--device-file`` and
    ``--calibration`` (checked now: a bad file is one line before anything opens; a kind that reads
    with the files it embeds refuses them). ``options`` go to the source kind (e.g. ``baudrate``).
    The session is not started."""
    from app.backend import Backend
    from app.session import Session
    from app.sources import parse_source_spec
    from devices.errors import InvalidValueError

    kind, _target = parse_source_spec(spec)
    if kind.embeds_files and (device_file or calibration):
        raise InvalidValueError(f"--device-file and --calibration do not apply to {kind.name}: (it is "
                                "read with the files it embeds, and a recording of it embeds them too)")
    backend = Backend(device_file=device_file, calibration=calibration)
    backend.files  # noqa: B018 - read and checked now
    opened = backend.open(spec, **options)
    session = Session(opened.source, opened.make_pipeline or backend.make_pipeline,
                      label=opened.label if label is None else label, files=opened.files)
    return backend, opened, session


def attach_pose(session, spec: str | None, jaw_from_pose: bool, say: Callable[[str], None]) -> None:
    """Give ``session`` the pose source ``spec`` (``--pose``; None: none), its lines (an absent server,
    skipped input, a silence) said through ``say``; ``jaw_from_pose``: its jaw angle is the jaw gap."""
    if spec is None:
        if jaw_from_pose:
            raise ValueError("--jaw-from-pose needs a pose source: --pose SPEC")
        return
    from app.pose_feed import PoseFeed
    from devices.poses import open_pose_source

    hinge = session.files.device_config.hinge_mm if session.files is not None else None
    feed = PoseFeed(open_pose_source(spec, log=say), hinge_mm=hinge, jaw_gap_from_pose=jaw_from_pose)
    session.on_pose_status = say
    session.set_pose_feed(feed)


def pose_summary(session) -> str:
    """``; N tool poses from SPEC (B skipped)`` for a command's last line ("" without a pose source)."""
    feed = session.pose_feed
    if feed is None:
        return ""
    st = feed.source.stats
    skipped = f", {st.bad} skipped ({st.last_bad})" if st.bad else ""
    return f"; {st.poses} tool poses from {feed.label}{skipped}"


def run_headless(session, options: HeadlessOptions, stop: threading.Event) -> HeadlessEnd:
    """Run ``session`` (not started yet) to its end; always stops it (its log closed)."""
    scheduled = sorted(options.scheduled_markers)
    replayed = list(options.replayed_markers)
    warned: set[str] = set()
    told = 0  # the session's sensor warnings told so far
    state = None
    end = HeadlessEnd("interrupted")
    try:
        if not stop.is_set():  # a signal during start-up: nothing is opened
            session.start()
        while not stop.is_set():
            session.poll(timeout=POLL_S)
            if session.state is not state:
                state = session.state
                if options.on_state is not None:
                    options.on_state(state, session.state_reason)
            if (why := _failure(session, options.describe)) is not None:
                end = HeadlessEnd(f"error: {why}", why)
                break
            warning = session.pipeline_error
            if warning and warning not in warned and options.on_warning is not None:
                warned.add(warning)
                options.on_warning(warning)
            told = _tell(session, options, told)
            now = time.monotonic()
            since_first = None if session.first_frame_at_s is None else now - session.first_frame_at_s
            if options.duration_s is not None and since_first is not None and session.until_s is None:
                # frames that arrive after the duration are not the recording's, however late
                # this loop reads them (a loaded machine)
                session.until_s = session.first_frame_at_s + options.duration_s
            _markers(session, scheduled, replayed, options.typed_markers, since_first)
            if session.until_s is not None and now >= session.until_s:
                end = HeadlessEnd("duration reached")
                break
            if state is SourceState.STOPPED:  # stopped by itself: the end of a log
                end = HeadlessEnd("source stopped")
                break
    except BaseException:
        session.stop("error")  # a bug here must not cost the log its end either
        raise
    if session.first_frame_at_s is not None:
        last = time.monotonic() if session.until_s is None else min(time.monotonic(), session.until_s)
        end.elapsed_s = last - session.first_frame_at_s
    session.stop(end.reason)
    _tell(session, options, told)  # what the frames read while it stopped said
    end.markers_not_reached = scheduled
    if end.error is None and session.error:  # the recording failed while it closed
        end.error = session.error
    return end


def _tell(session, options: HeadlessOptions, told: int) -> int:
    """Each sensor warning the session made since ``told`` of them were told; how many are told now."""
    if options.on_sensor_warning is not None:
        for text in session.warnings[told:]:
            options.on_sensor_warning(text)
    return len(session.warnings)


def _failure(session, describe: str) -> str | None:
    """One line when the run cannot go on: the source gave up, the log or the outlets stopped,
    or nothing has arrived for ``no_frames_alarm_s``."""
    if session.source.error is not None:  # a source that gave up: its error names it
        return " ".join(str(session.source.error).split()) or type(session.source.error).__name__
    if session.error:
        return session.error
    alarm = session.no_frames_alarm
    if alarm is not None:
        return f"{describe}: {alarm}" if describe else alarm
    return None


def _markers(session, scheduled, replayed, typed, since_first: float | None) -> None:
    """Scheduled markers whose time has come (with their own ``t_s``), typed ones now, and a
    replayed log's markers as the replay passes them (on LSL, with their time in the log)."""
    while scheduled and since_first is not None and scheduled[0][0] <= since_first:
        at_s, text = scheduled.pop(0)
        session.add_marker(text, t_s=at_s)
    while typed is not None:
        try:
            session.add_marker(typed.get_nowait())
        except queue.Empty:
            break
    while replayed and session.source.position_s >= replayed[0].time_s:
        e = replayed.pop(0)
        if session.publisher is not None:
            session.publisher.marker(e.text, log_time_s=float(e.time_s))


def stdin_lines() -> queue.SimpleQueue:
    """A queue that gets each non-empty line of standard input, read on a daemon thread."""
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()

    def read() -> None:
        try:
            for line in sys.stdin:
                if line.strip():
                    lines.put(line.strip())
        except (OSError, ValueError):  # no usable stdin (closed, not text): no markers from it
            pass

    if sys.stdin is not None:
        threading.Thread(target=read, name="stdin markers", daemon=True).start()
    return lines
