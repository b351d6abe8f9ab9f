"""The window's "Tool pose" setting: what a person types, the poses of a JSON-lines writer written apart
recorded beside the frames, the status line saying what it delivers and that it went silent."""

from __future__ import annotations

import json

import numpy as np
from mcap.reader import make_reader
from PySide6 import QtCore

from app.backend import Backend
from tests.igtl.pose_senders import JsonLinesWriter


def test_tool_pose_setting_records_poses_and_says_when_silent(make_window, qtbot, tmp_path, monkeypatch):
    fifo = tmp_path / "poses.fifo"
    writer = JsonLinesWriter(fifo, count=40, period_s=0.05)
    w = make_window(Backend(record_dir=tmp_path, seed=3), source="sim:liver-with-tumour")
    assert w.parameters["pose_source"] == "" and w.session.pose_feed is None
    editor = w.settings_form.widgets["pose_source"]
    editor.setFocus()
    qtbot.keyClicks(editor, f"jsonl:{fifo}")  # what a person does: type it, press Enter
    qtbot.keyClick(editor, QtCore.Qt.Key.Key_Return)
    qtbot.waitUntil(lambda: w.session.pose_feed is not None, timeout=3000)
    w.monitor.logic.set_recording(True)
    qtbot.waitUntil(lambda: "tool pose:" in w.status.text() and " poses from jsonl:" in w.status.text(),
                    timeout=5000)
    writer.thread.join(10)
    qtbot.waitUntil(lambda: "tool pose: silent" in w.status.text(), timeout=5000)  # not a stale pose
    w.grab_composite().save(str(tmp_path / "window-pose.png"))
    path = w.monitor.logic.set_recording(False)
    with open(path, "rb") as f:
        poses = [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages()
                 if ch.topic == "/palpate/poses"]
    assert len(poses) >= 30
    for p in poses:
        k = round((p["matrix"][0][3] - 10.0) / 0.5)
        np.testing.assert_allclose(np.array(p["matrix"]), JsonLinesWriter.expected(k), atol=1e-12)
    # cleared: no pose source any more
    editor.clear()
    qtbot.keyClick(editor, QtCore.Qt.Key.Key_Return)
    qtbot.waitUntil(lambda: w.session.pose_feed is None, timeout=3000)
    # a bad spec is one line in the status bar (as a person sees it, not raised), the source still open
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")
    qtbot.keyClicks(editor, "tracker:1")
    qtbot.keyClick(editor, QtCore.Qt.Key.Key_Return)
    qtbot.waitUntil(lambda: "expected one of" in w.statusBar().currentMessage(), timeout=3000)
    assert "tracker:1" in w.last_error and "\n" not in w.last_error
    assert w.session is not None and w.session.pose_feed is None
