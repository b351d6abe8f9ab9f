"""The library in the real window: Review opens logs from a searchable list, Training asks the
trainee's name once and plots their history, Monitor's recordings are indexed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PySide6 import QtCore

from app.backend import Backend
from app.library.entry import read_log_entry
from app.library.store import Library
from devices.emulator import Emulator
from devices.errors import InvalidValueError
from tests.recording_util import synthetic_block, write_log

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def backend(tmp_path):
    return Backend(record_dir=tmp_path / "recordings", seed=3)


def simulate(out, *extra):
    proc = subprocess.run([sys.executable, "-m", "app", "simulate", "--tissue", "liver-with-tumour",
                           "--position-mm", "20", "12", "--duration", "1", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr


def test_review_opens_logs_from_a_searchable_library_list(make_window, backend, qtbot, tmp_path,
                                                          monkeypatch):
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    simulate(first, "--trial", "T-A", "--operator", "ann")
    simulate(second, "--trial", "T-B", "--note", "nodule at the tip")
    gone = tmp_path / "gone.mcap"
    write_log(gone, synthetic_block(200))
    with Library() as lib:
        lib.add_log(read_log_entry(gone), trial="T-C")
    gone.unlink()
    w = make_window(backend, mode="review")
    lst = w.review.library.logs
    qtbot.waitUntil(lambda: lst.count() == 3, timeout=3000)
    texts = [lst.item(i).text() for i in range(3)]
    assert "gone.mcap" in texts[0] and "[missing]" in texts[0]  # newest first, never dropped
    assert "second.mcap" in texts[1] and "T-B" in texts[1] and "first.mcap" in texts[2]
    assert "1 missing" in w.review.library.count.text()
    qtbot.keyClicks(w.review.library.search, "nodule")  # the note is searched too
    qtbot.waitUntil(lambda: lst.count() == 1, timeout=2000)
    assert "second.mcap" in lst.item(0).text()
    w.review.library.search.clear()
    qtbot.waitUntil(lambda: lst.count() == 3, timeout=2000)
    item = next(lst.item(i) for i in range(3) if "first.mcap" in lst.item(i).text())
    lst.setCurrentItem(item)
    qtbot.mouseClick(w.review.library.open, QtCore.Qt.MouseButton.LeftButton)
    assert w.mode == "review" and w.review.logic.replay is not None
    assert w.review.logic.replay.duration_s == pytest.approx(1.0, abs=0.01)
    assert "first.mcap" in w.review.path.text()
    w.grab_composite().save(str(tmp_path / "review-library.png"))
    missing = lst.item(0).data(QtCore.Qt.ItemDataRole.UserRole)
    with pytest.raises(InvalidValueError, match="no longer there"):
        w.review.logic.open_library_log(missing)
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")  # as a user meets it: a message, the log stays open
    lst.itemActivated.emit(lst.item(0))
    assert "no longer there" in (w.last_error or "") and "first.mcap" in w.review.path.text()


def test_training_asks_the_name_once_and_plots_the_history(make_window, backend, qtbot, tmp_path):
    w = make_window(backend, source="sim:liver-tumour")
    tp = w.training
    box = tp.trainee
    assert tp.logic.trainee is None and "not set" in box.name.text() and box.prompt.isHidden()
    tp.logic.mark(20.0, 12.0)  # on the hidden tumour
    qtbot.mouseClick(tp.reveal, QtCore.Qt.MouseButton.LeftButton)  # the session is never blocked
    assert box.prompt.isVisible() and box.answer.hasFocus()  # asked inline
    assert "not saved" in tp.score.text() and "hits 1" in tp.score.text().replace("</b>", "")
    qtbot.keyClicks(box.answer, "  Ann   Lee ")
    qtbot.keyClick(box.answer, QtCore.Qt.Key.Key_Return)
    assert tp.logic.trainee == "Ann Lee" and box.prompt.isHidden() and "Ann Lee" in box.name.text()
    assert "saved for Ann Lee" in tp.score.text()  # the score revealed before the name is kept
    assert [p.hit_rate for p in box.plot.points] == [1.0]
    qtbot.mouseClick(tp.reveal, QtCore.Qt.MouseButton.LeftButton)  # the same attempt again
    assert len(box.plot.points) == 1
    qtbot.mouseClick(tp.start, QtCore.Qt.MouseButton.LeftButton)  # a new attempt: not asked again
    assert box.prompt.isHidden()
    tp.logic.mark(5.0, 5.0)
    qtbot.mouseClick(tp.reveal, QtCore.Qt.MouseButton.LeftButton)
    assert [(p.hit_rate, p.false_marks) for p in box.plot.points] == [(1.0, 0), (0.0, 1)]
    assert "2 sessions" in box.plot.caption()
    w.grab_composite().save(str(tmp_path / "training-history.png"))
    qtbot.mouseClick(box.change, QtCore.Qt.MouseButton.LeftButton)  # another trainee takes over
    assert box.prompt.isVisible() and box.answer.text() == "Ann Lee"
    box.answer.setText("Bo")
    qtbot.mouseClick(box.ok, QtCore.Qt.MouseButton.LeftButton)
    assert tp.logic.trainee == "Bo" and box.plot.points == [] and "no scored sessions" in box.plot.caption()
    proc = subprocess.run([sys.executable, "-m", "app", "library", "scores", "--trainee", "ann lee",
                           "--json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    scores = json.loads(proc.stdout)["scores"]
    assert [(s["hits"], s["false_marks"], s["via"], s["scenario"]) for s in scores] == [
        (1, 0, "window", "liver-tumour"), (0, 1, "window", "liver-tumour")]


def test_training_without_a_name_says_the_score_is_not_stored(make_window, backend, qtbot):
    w = make_window(backend, source="sim:liver-tumour")
    tp = w.training
    qtbot.mouseClick(tp.reveal, QtCore.Qt.MouseButton.LeftButton)
    assert "not saved" in tp.score.text() and "no trainee" in tp.score.text()
    tp.trainee.prompt.hide()  # dismissed without an answer
    qtbot.mouseClick(tp.start, QtCore.Qt.MouseButton.LeftButton)
    assert tp.trainee.prompt.isHidden()  # asked once
    with Library(writable=False) as lib:
        assert lib.trainees() == []


@pytest.mark.parametrize("library_ok", [True, False])
def test_monitor_recordings_are_added_to_the_library(make_window, backend, qtbot, tmp_path,
                                                     monkeypatch, library_ok):
    if not library_ok:
        broken = tmp_path / "broken.sqlite"
        broken.write_bytes(b"not a database" * 100)
        monkeypatch.setenv("PALPATE_LIBRARY", str(broken))
    link = tmp_path / "ttyPALPATE"
    with Emulator(str(link)) as _emu:
        w = make_window(backend, mode="monitor")
        w.monitor.port.setEditText(str(link))
        qtbot.mouseClick(w.monitor.connect_btn, QtCore.Qt.MouseButton.LeftButton)
        qtbot.waitUntil(lambda: w.session is not None and w.session.stats.frames > 200, timeout=8000)
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
        path = w.session.recorder.path
        frames0 = w.session.stats.frames
        # the recording begins with the next block read: a block's frames fewer than were read since
        qtbot.waitUntil(lambda: w.session.stats.frames > frames0 + 400, timeout=5000)
        qtbot.mouseClick(w.monitor.record, QtCore.Qt.MouseButton.LeftButton)
    assert Path(path).is_file()  # the log is saved whatever the library does
    if library_ok:
        with Library(writable=False) as lib:
            (entry,) = lib.logs()
        assert entry["path"] == str(path) and entry["frames"] > 300 and entry["status"] == "ok"
        assert "not added" not in w.monitor.rec_label.text()
    else:
        assert "not added to the library" in w.monitor.rec_label.text()
        assert "warning" in w.statusBar().currentMessage() and str(broken) in w.statusBar().currentMessage()
