"""The real window on the real sources and pipeline: simulator, serial over a pty, replay of a log."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from PySide6 import QtCore

from app.backend import Backend
from devices.emulator import Emulator
from devices.log import open_recording
from devices.types import SourceState


@pytest.fixture
def backend(tmp_path):
    return Backend(record_dir=tmp_path / "recordings", seed=3)


def wait_maps(qtbot, w, timeout=8000):
    qtbot.waitUntil(lambda: w.session is not None and w.session.live and w.session.stats.frames > 300,
                    timeout=timeout)


def connect_monitor(make_window, backend, qtbot, link):
    """A Monitor window connected to the port at ``link`` as a user does it, once its maps flow."""
    w = make_window(backend, mode="monitor")
    w.monitor.port.setEditText(str(link))
    qtbot.mouseClick(w.monitor.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    wait_maps(qtbot, w)
    return w


def test_simulator_end_to_end(make_window, backend, qtbot):
    w = make_window(backend, source="sim:liver-tumour")
    assert w.mode == "training"
    wait_maps(qtbot, w)
    assert not w.view.no_data_shown
    assert w.session.state is SourceState.STREAMING
    assert "streaming" in w.status.text() and not w.status.alarm
    tm = w.session.latest
    assert tm.class_index.shape == (tm.info.rows, tm.info.cols)
    w.training.tissue.setFocus()
    qtbot.keyClick(w.training.tissue, QtCore.Qt.Key.Key_Left, QtCore.Qt.KeyboardModifier.ShiftModifier)
    assert w.training.logic.trainer.sim.position_mm == pytest.approx((25.0, 15.0))
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Down)
    assert w.training.logic.trainer.sim.position_mm == pytest.approx((25.0, 14.0))
    assert len(w.training.logic.trainer.session.grasps) >= 2
    w.training.tissue.moved.emit(20.0, 12.0)  # what a click on the drawing at (20, 12) mm sends
    qtbot.mouseClick(w.training.mark, QtCore.Qt.MouseButton.LeftButton)
    assert w.training.tissue.marks == [(20.0, 12.0)]
    qtbot.mouseClick(w.training.reveal, QtCore.Qt.MouseButton.LeftButton)
    score = w.training.logic.trainer.session.reveal()  # the same score again (reveal is idempotent)
    assert score.hits == 1 and score.false_marks == 0
    assert "hits 1" in w.training.score.text()


def test_serial_end_to_end_unplug_shows_no_data_and_cues(make_window, backend, qtbot, tmp_path):
    link = tmp_path / "ttyPALPATE"
    emu = Emulator(str(link))
    emu.start()
    try:
        w = connect_monitor(make_window, backend, qtbot, link)
        assert not w.view.no_data_shown
        # the emulator's synthetic signal has no jaw encoder: the thickness is the device file's, and says so
        assert w.taxel_panel.labels["thickness"].text() == "assumed 3.0 +- 1.0 mm"
        assert w.taxel_panel.labels["jaw gap"].text() == "none reported"
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
        assert w.monitor.logic.recording
        w.monitor.marker_text.setText("first look")
        qtbot.mouseClick(w.monitor.marker, QtCore.Qt.MouseButton.LeftButton)
        frames0 = w.session.stats.frames
        qtbot.waitUntil(lambda: w.session.stats.frames > frames0 + 300, timeout=5000)
        emu.stop()  # the cable is pulled
        qtbot.waitUntil(lambda: w.view.no_data_shown, timeout=3000)
        assert w.session.state in (SourceState.STALLED, SourceState.DISCONNECTED)
        assert w.status.alarm
        qtbot.waitUntil(lambda: "sensor_lost" in w.cues_heard, timeout=3000)
        # without data the grasp force is unknown: only the sensor-lost alert remains
        assert [a.kind for a in w.session.active_alerts] == ["sensor_lost"]
        assert "sensor" in w.alerts.active.text().lower() or w.alerts.list.count() > 0
        path = w.session.recorder.path
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
        assert not w.monitor.logic.recording
    finally:
        emu.stop()
    rec = open_recording(path)
    try:
        assert rec.frames > 300
        assert any(e.kind == "marker" and e.text == "first look" for e in rec.events)
        # the outage is in the log as the source lived it, so a replay shows it as a stall
        states = [e.data["state"] for e in rec.events if e.kind == "state"]
        assert "stalled" in states or "disconnected" in states, states
    finally:
        rec.close()


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs") / "liver.mcap"
    proc = subprocess.run([sys.executable, "-m", "app", "simulate", "--tissue", "liver-with-tumour",
                           "--position-mm", "20", "12", "--duration", "4", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


def test_replay_end_to_end(make_window, backend, qtbot, sim_log):
    w = make_window(backend, source=f"log:{sim_log}")
    assert w.mode == "review"
    rp = w.review.logic.replay
    assert rp.duration_s == pytest.approx(4.0, abs=0.1)
    if not rp.playing:
        w.review.logic.play(True)
    w.review.logic.set_speed(4.0)
    assert rp.src.speed == 4.0
    wait_maps(qtbot, w)
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Space)
    assert not rp.playing
    w.review.logic.seek(1.0)
    assert rp.position_s == pytest.approx(1.0, abs=0.01)
    idx = rp.src.frame_index
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Right)
    qtbot.waitUntil(lambda: rp.src.frame_index == idx + 1, timeout=1000)
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Right, QtCore.Qt.KeyboardModifier.ShiftModifier)
    assert rp.position_s == pytest.approx(2.0, abs=0.05)
    tl = w.review.timeline
    qtbot.mouseClick(tl, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(int(tl._x(3.0)), 10))
    assert rp.position_s == pytest.approx(3.0, abs=0.05)
    w.review.loop.setChecked(True)
    assert rp.src.loop == pytest.approx((0.0, rp.duration_s))
    w.review.loop.setChecked(False)
    assert rp.src.loop is None


def test_bad_sources_are_one_line_errors(make_window, backend, qtbot, tmp_path, monkeypatch):
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")
    w = make_window(backend, mode="review")
    w._act(lambda: w.review.logic.open_log(str(tmp_path / "missing.mcap")))
    assert "missing.mcap" in w.last_error
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log at all")
    w._act(lambda: w.review.logic.open_log(str(bad)))
    assert "bad.mcap" in w.last_error
    w._act(lambda: w.monitor.logic.connect(str(tmp_path / "no-such-port")))
    qtbot.wait(100)
    assert w.session is None or w.session.state is not SourceState.STREAMING


def test_simulated_rubber_sample_shows_its_class_everywhere(make_window, backend, qtbot):
    """Known simulated input, real pipeline: paper sample 1 (112 kPa) is 'hard' at every taxel."""
    import numpy as np
    from PySide6 import QtGui

    from app.palette import taxel_table
    from app.window import image_array
    from feedback.types import Flag
    w = make_window(backend, source="sim:rubber-sample-1")
    w.view.set_camera("top")

    def holding():
        m = w.session.latest if w.session is not None else None
        return m is not None and m.live and bool((np.asarray(m.flag) == Flag.OK).all())
    qtbot.waitUntil(holding, timeout=10000)
    w.timer.stop()  # from here the test ticks by hand and checks the map the last tick drew
    deadline = time.monotonic() + 10.0
    w.tick()
    while not holding():  # a loaded machine may have let the grasp release meanwhile: on to the next hold
        assert time.monotonic() < deadline, "no hold of the grasp within 10 s"
        qtbot.wait(20)
        w.tick()
    m = w.session.latest
    names = w.view.class_names
    assert (np.asarray(m.class_index) == names.index("hard")).all()
    # the readings' thickness: measured from the simulator's jaw gap, the sheet's 3 mm as its encoder reads it
    # (an offset of its own within 3 of the device file's 0.05 mm sd)
    text = w.taxel_panel.labels["thickness"].text()
    assert text.startswith("measured ") and text.endswith(" +- 0.05 mm")
    assert float(text.split()[1]) == pytest.approx(3.0, abs=0.15)
    assert w.taxel_panel.labels["jaw gap"].text().endswith(" mm")
    qimg = w.view.grab_image()
    img = image_array(qimg)
    colour = taxel_table(len(names))[names.index("hard")].astype(int)
    ratio = w.view.vtk_widget.devicePixelRatioF()
    for r in range(0, m.info.rows, 3):
        for c in range(0, m.info.cols, 2):
            p = w.view.taxel_display_position(r, c)
            px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
            assert np.abs(px - colour).max() < 60, ((r, c), px, colour)
    from test_audio_and_images import REFERENCE, UPDATE
    ref_path = REFERENCE / f"jaw_top_rubber1_{qimg.width()}x{qimg.height()}.png"
    if UPDATE or not ref_path.exists():
        assert UPDATE, f"missing reference {ref_path.name}: run with PALPATE_UPDATE_REFERENCE=1 once"
        qimg.save(str(ref_path))
    ref = image_array(QtGui.QImage(str(ref_path)))
    diff = np.abs(ref.astype(int) - img.astype(int)).max(axis=2)
    assert diff.mean() < 6.0 and (diff > 60).mean() < 0.02, (diff.mean(), (diff > 60).mean())


def test_free_tissue_shows_its_own_name_not_a_scenario(make_window, backend, qtbot):
    for tissue in ("liver-with-tumour", "rubber-sample-1"):
        w = make_window(backend, source=f"sim:{tissue}")
        assert w.mode == "training"
        shown = w.training.scenario.currentText() or w.training.scenario.placeholderText()
        assert tissue in shown, shown
        assert tissue in w.training.description.text() or tissue in shown
        w.close()


def test_training_mode_on_a_log_shows_where_the_log_grasped(make_window, backend, qtbot, sim_log):
    w = make_window(backend, source=f"log:{sim_log}", mode="training")
    w.set_mode("training")
    assert w.training.tissue.position_mm == pytest.approx((20.0, 12.0))
    assert "liver-with-tumour" in w.training.description.text()
    assert w.training.logic.trainer is None  # a log cannot be steered: the grasper stays where it was recorded
    with pytest.raises(ValueError, match="no training scenario"):
        w.training.logic.move(30.0, 15.0)


def test_review_mode_on_a_live_source_says_what_streams(make_window, backend, qtbot):
    w = make_window(backend, source="sim:liver-with-tumour")
    w.set_mode("review")
    text = w.review.path.text()
    assert "no log open" not in text and "liver-with-tumour" in text
    assert w.review.events.count() == 0 and w.review.timeline.duration_s == 0.0


def test_a_static_grasp_shows_held_readings_faded_and_says_how_old(make_window, backend, qtbot, tmp_path):
    import numpy as np

    from app.palette import faded
    from app.window import image_array

    log = tmp_path / "static.mcap"
    proc = subprocess.run([sys.executable, "-m", "app", "simulate", "--tissue", "rubber-sample-3", "--position-mm",
                           "30", "15", "--duration", "5", "--hold", "--vibration-n", "0", "--out", str(log)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    w = make_window(backend, source=f"log:{log}")
    w.view.set_camera("top")
    if not w.review.logic.replay.playing:
        w.review.logic.play(True)
    w.select_taxel((8, 4))

    def holding():
        m = w.session.latest if w.session is not None else None
        return m is not None and m.live and m.held is not None and bool(np.asarray(m.held).all())
    qtbot.waitUntil(holding, timeout=15000)
    w.timer.stop()
    w.tick()
    qtbot.waitUntil(lambda: " held " in w.taxel_panel.labels["modulus"].text(), timeout=3000)
    assert "kPa" in w.taxel_panel.labels["modulus"].text()
    m = w.session.latest
    fresh = w.view._colours.taxel_rgb(m, len(w.view.class_names))
    img = image_array(w.view.grab_image())
    ratio = w.view.vtk_widget.devicePixelRatioF()
    p = w.view.taxel_display_position(8, 4)
    px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
    want = faded(fresh[8 * m.info.cols + 4][None])[0].astype(int)
    plain = fresh[8 * m.info.cols + 4].astype(int)
    assert np.abs(px - want).max() < 40 and np.abs(px - want).max() < np.abs(px - plain).max(), (px, want, plain)


def test_a_recording_from_the_window_stores_what_the_link_lost_while_it_recorded(make_window, backend, qtbot,
                                                                                 tmp_path):
    """The log's summary says the corrupt packets of its own time, not zeros (nor the session's before it)."""
    link = tmp_path / "ttyPALPATE"
    emu = Emulator(str(link), tx_fifo_s=1.0)
    emu.start()
    try:
        w = connect_monitor(make_window, backend, qtbot, link)
        emu.inject("bitflip=2")  # before the recording: not the log's
        qtbot.waitUntil(lambda: w.session.source.stats.corrupt >= 1, timeout=5000)
        time.sleep(0.3)
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
        before = w.session.source.stats.corrupt
        frames0 = w.session.stats.frames
        emu.inject("bitflip=3")
        qtbot.waitUntil(lambda: w.session.source.stats.corrupt > before
                        and w.session.stats.frames > frames0 + 300, timeout=8000)
        time.sleep(0.3)
        path = w.session.recorder.path
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
        during = w.session.source.stats.corrupt - before
    finally:
        emu.stop()
    with open_recording(path) as rec:
        assert before >= 1 and during >= 1
        assert rec.stats.corrupt == during
