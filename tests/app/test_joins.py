"""Nothing lost at the joins of a trial day: a recording stopped and started again, a setting
changed while recording, a source that never connects. The real Backend, Session and recorder;
the window where it is the window's behaviour."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from app.backend import Backend
from app.session import Session
from devices.log import open_recording

ROOT = Path(__file__).resolve().parents[2]


def poll_for(session, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.poll(0.02)


def test_a_recording_stopped_and_started_again_says_what_was_not_recorded(tmp_path):
    backend = Backend(record_dir=tmp_path, seed=1)
    opened = backend.open("sim:liver-with-tumour")
    s = Session(opened.source, backend.make_pipeline, label="joins", files=opened.files)
    s.start()
    try:
        poll_for(s, 0.5)
        read_before = s.frames_read
        s.start_recording(backend.make_recorder(s))
        poll_for(s, 1.0)
        first = s.stop_recording().path
        first_frames = s.last_recording.frames
        poll_for(s, 0.7)  # not recorded
        s.start_recording(backend.make_recorder(s))
        poll_for(s, 1.0)
        read_during = s.frames_read - read_before
        second = s.stop_recording().path
    finally:
        s.stop()
    with open_recording(second) as rec:
        joined = [e for e in rec.events if e.kind == "recording"]
        second_frames = rec.frames
    assert len(joined) == 1, "the second log says it continues the first"
    d = joined[0].data
    assert d["previous_log"] == str(first) and d["previous_frames"] == first_frames
    assert d["gap_s"] >= 0.7 and d["previous_stop_reason"] == "stopped"
    # every frame the session read from the first start to the second stop: in a log, or counted
    assert first_frames + d["frames_not_recorded"] + second_frames == read_during
    # some were read between the two (how many depends on the machine's load: a starved simulator
    # catches up later; 1170 for a 0.7 s poll under a load of 20): the identity above is the check
    assert d["frames_not_recorded"] > 0
    with open_recording(first) as rec:
        assert not [e for e in rec.events if e.kind == "recording"]  # the first follows nothing


def test_a_setting_changed_while_recording_is_an_event_at_its_moment(tmp_path):
    """The overforce threshold changes what the alerts mean, muting what the surgeon hears: the
    log starts with every setting and gets each change, and the alerts after it follow it."""
    from app.modes.monitor import MonitorLogic
    from app.parameters import Parameters
    from app.qtapp import ReadOnlySettings
    from app.window_logic import WindowLogic

    class Store(dict):
        def value(self, key, default):
            return self.get(key, default)

    logic = WindowLogic(Backend(record_dir=tmp_path, seed=2), Parameters(ReadOnlySettings(Store())))
    monitor = MonitorLogic(logic)
    logic.open("sim:liver-with-tumour")
    s = logic.session
    try:
        poll_for(s, 1.0)
        path = monitor.set_recording(True)
        poll_for(s, 1.0)
        logic.parameters.set("muted", True)
        logic.parameters.set("overforce_threshold_n", 1.0)  # far below the simulated 6 N grasp
        poll_for(s, 3.0)
        logic.parameters.set("overforce_threshold_n", 1.0)  # the same value: not a change
        monitor.set_recording(False)
    finally:
        logic.detach()
    with open_recording(path) as rec:
        settings = [(e.data["key"], e.data["value"], e.time_s) for e in rec.events if e.kind == "setting"]
        overforce = [e for e in rec.events if e.kind == "alert" and e.data.get("alert") == "overforce"]
    at_start = {k: v for k, v, t in settings if t == settings[0][2]}
    assert at_start == {"colour_mode": "class", "overforce_threshold_n": 12.0, "muted": False,
                        "volume": 0.6, "publish_lsl": False, "serve_igtl": False,
                        "pose_source": "", "jaw_gap_from_pose": False}
    changes = settings[len(at_start):]
    assert [(k, v) for k, v, _t in changes] == [("muted", True), ("overforce_threshold_n", 1.0)]
    assert overforce and overforce[0].time_s >= changes[-1][2]  # raised after, and because of, it


def test_an_lsl_stream_that_does_not_exist_is_one_line_naming_it(tmp_path, stream_name):
    from tests.lsl.conftest import lsl_env

    proc = subprocess.run([sys.executable, "-m", "app", "record", "--source", f"lsl:{stream_name}",
                           "--out", str(tmp_path / "never.mcap")], cwd=ROOT, capture_output=True,
                          text=True, timeout=90, env=lsl_env())
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"resolving LSL stream '{stream_name}'" in lines[0] and "no frames in 10 s" in lines[0]
    assert not (tmp_path / "never.mcap").exists()


def test_the_window_raises_an_alarm_for_a_source_that_never_delivers(make_window, qtbot, monkeypatch,
                                                                       stream_name):
    import app.session

    monkeypatch.setattr(app.session, "NO_FRAMES_ALARM_S", 1.0)
    w = make_window(Backend(), source=f"lsl:{stream_name}")
    qtbot.waitUntil(lambda: w.status.alarm, timeout=15000)
    assert f"resolving LSL stream '{stream_name}'" in w.status.text()
    assert w.view.no_data_shown and "no frames in" in w.view._no_data_reason  # noqa: SLF001
