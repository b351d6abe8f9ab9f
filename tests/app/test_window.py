"""The window with a fake backend: modes render, controls drive the model, close is clean."""

from __future__ import annotations

import numpy as np
import pytest
from fakes import INFO
from PySide6 import QtCore

from app.jaw_view import JawView
from app.palette import taxel_table
from app.window import image_array
from devices.types import SourceState


def wait_live(qtbot, w, timeout=3000):
    qtbot.waitUntil(lambda: w.session is not None and w.session.live and not w.view.no_data_shown, timeout=timeout)
    qtbot.wait(80)


def test_training_mode_renders_classes(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    assert w.mode == "training"
    wait_live(qtbot, w)
    w.view.set_camera("top")
    img = image_array(w.view.grab_image())
    assert img.mean() > 20, "picture is black"
    table = taxel_table(3)
    for (r, c), cls in (((1, 4), 0), ((7, 4), 1), ((12, 4), 2)):
        p = w.view.taxel_display_position(r, c)
        ratio = w.view.vtk_widget.devicePixelRatioF()
        px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
        assert np.abs(px - table[cls].astype(int)).max() < 60, (r, c, px, table[cls])


@pytest.mark.parametrize("mode, source", [("monitor", "serial:/dev/ttyFAKE0"), ("review", "log:fake.mcap")])
def test_other_modes_open_and_render(make_window, fake_backend, qtbot, mode, source):
    w = make_window(fake_backend, source=source)
    assert w.mode == mode
    if mode == "review":
        w.review.logic.play(True)
    wait_live(qtbot, w)
    img = image_array(w.grab_composite())
    assert img.mean() > 20
    assert img.shape[0] > 500 and img.shape[1] > 1000


def test_no_data_before_streaming_and_after_unplug_with_sensor_lost_cue(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="serial:/dev/ttyFAKE0")
    wait_live(qtbot, w)
    assert not w.status.alarm
    w.select_taxel((3, 2))
    assert "kPa" in w.taxel_panel.labels["modulus"].text()
    w.session.source.unplug()
    qtbot.waitUntil(lambda: w.view.no_data_shown, timeout=2000)
    assert w.status.alarm
    assert "sensor_lost" in w.cues_heard
    assert w.session.selected == (3, 2)
    assert w.taxel_panel.labels["modulus"].text() == "no data"
    assert "disconnected" in w.status.text()


def test_select_taxel_by_click(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    wait_live(qtbot, w)
    w.view.set_camera("top")
    w.view.render()
    p = w.view.taxel_display_position(12, 3)
    qtbot.mouseClick(w.view.vtk_widget, QtCore.Qt.MouseButton.LeftButton, pos=p)
    qtbot.waitUntil(lambda: w.session.selected == (12, 3), timeout=2000)
    assert "row 12, col 3" in w.taxel_panel.labels["taxel"].text()
    assert "hard" in w.taxel_panel.labels["class"].text()
    assert "kPa" in w.taxel_panel.labels["modulus"].text()


def test_monitor_connect_record_marker_disconnect(make_window, fake_backend, qtbot, settings):
    w = make_window(fake_backend, mode="monitor")
    assert w.session is None
    w.monitor.port.setEditText("/dev/ttyFAKE0")
    qtbot.mouseClick(w.monitor.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    wait_live(qtbot, w)
    assert settings.value("last_port") == "serial:/dev/ttyFAKE0"  # the spec of the port picked
    qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
    assert w.monitor.logic.recording
    w.monitor.marker_text.setText("bleeding")
    qtbot.mouseClick(w.monitor.marker, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: fake_backend.recorders[0].frames > 0, timeout=2000)
    assert fake_backend.recorders[0].markers == ["bleeding"]
    qtbot.mouseClick(w.monitor.disconnect_btn, QtCore.Qt.MouseButton.LeftButton)
    assert fake_backend.recorders[0].stopped
    assert w.session is None and not w.monitor.logic.recording
    assert fake_backend.opened[-1].source.stopped


def test_connect_without_port_is_an_error_shown(make_window, fake_backend, qtbot, monkeypatch):
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")
    w = make_window(fake_backend, mode="monitor")
    w.monitor.port.setEditText("")
    qtbot.mouseClick(w.monitor.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    assert "no source" in w.last_error
    assert "no source" in w.statusBar().currentMessage()


def test_review_controls_drive_replay(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="log:fake.mcap")
    rp = w.review.logic.replay.src
    assert rp.paused
    assert w.review.timeline.markers == [(2.0, "incision"), (6.0, "tumour?")]
    assert w.review.timeline.alerts == [(4.0, "overforce")]
    assert w.review.events.count() == 3
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Space)
    assert not rp.paused
    w.review.speed.setCurrentIndex(w.review.speed.findData(4.0))
    assert rp.speed == 4.0
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Space)
    assert rp.paused
    tl = w.review.timeline
    qtbot.mouseClick(tl, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(tl.width() // 2, 10))
    assert rp.position_s == pytest.approx(5.0, abs=0.2)
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Right)
    assert rp.steps == 1
    pos = rp.position_s
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Left)
    assert rp.position_s < pos
    pos = rp.position_s
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Right, QtCore.Qt.KeyboardModifier.ShiftModifier)
    assert rp.position_s == pytest.approx(pos + 1.0)
    qtbot.mousePress(tl, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(20, 10))
    qtbot.mouseMove(tl, QtCore.QPoint(tl.width() - 8, 10))
    qtbot.mouseRelease(tl, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(tl.width() - 8, 10))
    assert rp.position_s == pytest.approx(10.0, abs=0.2)
    with pytest.raises(ValueError, match="0.1x to 10x"):
        w.review.logic.set_speed(20.0)


def test_training_move_mark_reveal(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    tr = w.training.logic.trainer
    tissue = w.training.tissue
    tissue.setFocus()
    qtbot.keyClick(tissue, QtCore.Qt.Key.Key_Left)
    assert tr.position_mm == (29.0, 15.0)
    qtbot.keyClick(tissue, QtCore.Qt.Key.Key_Up, QtCore.Qt.KeyboardModifier.ShiftModifier)
    assert tr.position_mm == (29.0, 20.0)
    target = tissue.to_px(20.0, 10.0).toPoint()
    qtbot.mouseClick(tissue, QtCore.Qt.MouseButton.LeftButton, pos=target)
    assert tr.position_mm == pytest.approx((20.0, 10.0), abs=0.5)
    qtbot.mouseClick(tissue, QtCore.Qt.MouseButton.RightButton, pos=target)
    assert len(tr.marks) == 1
    qtbot.mouseClick(w.training.reveal, QtCore.Qt.MouseButton.LeftButton)
    assert tr.revealed
    assert "hits 1" in w.training.score.text()
    assert tissue.truth == [(20.0, 10.0, 3.0)]


def test_settings_persist(make_window, fake_backend, qtbot, settings):
    w = make_window(fake_backend, source="sim:fake")
    w.settings_form.set_value("colour_mode", "modulus")
    w.settings_form.widgets["overforce_threshold_n"].setValue(22.0)
    w.settings_form.widgets["volume"].setValue(30)
    w.set_mode("monitor")
    w.close()
    w2 = make_window(fake_backend)
    assert w2.view.colour_mode == "modulus"
    assert w2.settings_form.widgets["overforce_threshold_n"].value() == 22.0
    assert w2.gauge.threshold_n == 22.0
    assert w2.settings_form.widgets["volume"].value() == 30
    assert w2.mode == "monitor"


def test_no_render_after_close(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    wait_live(qtbot, w)
    view = w.view
    w.close()
    n = JawView.renders
    view.mark_dirty()
    assert view.render() is False
    w.tick()
    qtbot.wait(150)
    assert JawView.renders == n
    assert not w.timer.isActive()
    assert w.session is None


def test_overforce_alert_and_gauge(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    w.settings_form.widgets["overforce_threshold_n"].setValue(5.0)
    wait_live(qtbot, w)
    qtbot.waitUntil(lambda: w.gauge.over, timeout=2000)
    assert "grasp force" in w.alerts.active.text()
    assert w.alerts.list.count() >= 1


def test_status_shows_rates(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    wait_live(qtbot, w)
    qtbot.waitUntil(lambda: w.session.rates.source_fps > 50, timeout=3000)
    assert "frames/s" in w.status.text()
    assert w.session.state is SourceState.STREAMING
    assert INFO.rows == w.view._geometry.rows


def test_trackball_drag_rotates_and_camera_presets(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    wait_live(qtbot, w)
    cam = w.view.renderer.GetActiveCamera()
    w.view.set_camera("top")
    assert cam.GetPosition()[2] > 0 and abs(cam.GetPosition()[0]) < 1e-6
    w.view.set_camera("side")
    assert cam.GetPosition()[1] < 0
    w.view.set_camera("iso")
    before = cam.GetPosition()
    vw = w.view.vtk_widget
    c = vw.rect().center()
    qtbot.mousePress(vw, QtCore.Qt.MouseButton.LeftButton, pos=c)
    for dx in range(10, 120, 10):
        qtbot.mouseMove(vw, QtCore.QPoint(c.x() + dx, c.y() + dx // 3))
        qtbot.wait(5)
    qtbot.mouseRelease(vw, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(c.x() + 110, c.y() + 36))
    after = cam.GetPosition()
    assert max(abs(a - b) for a, b in zip(before, after, strict=True)) > 1.0, "drag did not rotate the camera"
    assert w.session.selected is None, "a drag must not pick a taxel"
    with pytest.raises(ValueError, match="camera preset"):
        w.view.set_camera("under")


def test_a_device_the_pipeline_refuses_stops_with_a_message(make_window, fake_backend, qtbot):
    def refuse(info):
        raise ValueError(f"device {info.device_id} sends 16x8 but the device file describes 8x4")
    fake_backend.make_pipeline = refuse
    w = make_window(fake_backend, source="serial:/dev/ttyFAKE0")
    src = fake_backend.opened[-1].source
    qtbot.waitUntil(lambda: w.session is None, timeout=2000)
    assert "device file describes 8x4" in w.last_error
    assert "device file describes 8x4" in w.statusBar().currentMessage()
    assert src.stopped and w.view.no_data_shown
