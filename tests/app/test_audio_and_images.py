"""Audio without a device (with one: test_audio_sink.py), the stored reference picture, the screenshot command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from fakes import FakeSource
from PySide6 import QtGui

from app.palette import taxel_table
from app.window import image_array

REFERENCE = Path(__file__).parent / "reference"
UPDATE = os.environ.get("PALPATE_UPDATE_REFERENCE") == "1"

NO_AUDIO_SCRIPT = r"""
import sys
sys.path.insert(0, sys.argv[1])
from PySide6 import QtWidgets
app = QtWidgets.QApplication([])
from fakes import FakeBackend
from app.qtapp import make_settings
from app.window import MainWindow
w = MainWindow(FakeBackend(), make_settings(), source_spec="sim:fake", audio=True)
w.show()
for _ in range(20):
    app.processEvents()
    w.tick()
print("AVAILABLE", w.audio.available)
print("LABEL", w.audio_label.text())
print("STATUS", w.status.text())
print("LIVE", w.session.state.value)
w.shutdown()
"""


def test_no_audio_device_says_so_and_runs(tmp_path):
    env = dict(os.environ, PULSE_SERVER=f"unix:{tmp_path}/no-such-socket", QT_QPA_PLATFORM="offscreen",
               PALPATE_SETTINGS=str(tmp_path / "s.ini"), XDG_RUNTIME_DIR=str(tmp_path))
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, "-c", NO_AUDIO_SCRIPT, str(Path(__file__).parent)],
                          capture_output=True, text=True, timeout=120, env=env, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert out["AVAILABLE"] == "False"
    assert out["LABEL"].startswith("audio off")
    assert "audio off" in out["STATUS"]
    assert out["LIVE"] == "streaming"


def _top_view_image(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    w.resize(1280, 800)
    qtbot.waitUntil(lambda: w.session is not None and w.session.live and not w.view.no_data_shown, timeout=3000)
    w.view.set_camera("top")
    qtbot.wait(100)
    return w, w.view.grab_image()


def test_known_input_matches_reference_picture(make_window, fake_backend, qtbot):
    """Class colours at known taxels, and the whole jaw picture against a stored reference."""
    w, qimg = _top_view_image(make_window, fake_backend, qtbot)
    img = image_array(qimg)
    assert img.std() > 10 and img.mean() > 20, "picture is black or blank"
    ref_path = REFERENCE / f"jaw_top_classes_{qimg.width()}x{qimg.height()}.png"
    if UPDATE or not ref_path.exists():
        assert UPDATE, f"missing reference {ref_path.name}: run with PALPATE_UPDATE_REFERENCE=1 once"
        qimg.save(str(ref_path))
    ref = image_array(QtGui.QImage(str(ref_path)))
    assert ref.shape == img.shape
    diff = np.abs(ref.astype(int) - img.astype(int)).max(axis=2)
    assert diff.mean() < 6.0, f"mean difference {diff.mean():.1f} against {ref_path.name}"
    assert (diff > 60).mean() < 0.02, f"{(diff > 60).mean():.1%} of pixels differ strongly"
    table = taxel_table(3).astype(int)
    ratio = w.view.vtk_widget.devicePixelRatioF()
    for (r, c), colour in (((1, 2), table[0]), ((7, 6), table[1]), ((12, 0), table[2]),
                           ((14, 1), table[3]), ((14, 3), table[4]), ((14, 5), table[5])):
        p = w.view.taxel_display_position(r, c)
        px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
        assert np.abs(px - colour).max() < 60, ((r, c), px, colour)


def test_no_data_covers_the_view(make_window, fake_backend, qtbot):
    w, before = _top_view_image(make_window, fake_backend, qtbot)
    src: FakeSource = w.session.source
    src.unplug()
    qtbot.waitUntil(lambda: w.view.no_data_shown, timeout=2000)
    img = image_array(w.view.grab_image())
    table = taxel_table(3).astype(int)
    p = w.view.taxel_display_position(12, 0)
    ratio = w.view.vtk_widget.devicePixelRatioF()
    px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
    assert np.abs(px - table[2]).max() > 60, "a class colour still shows through 'no data'"
    # the sheet covers every corner of the view
    h, wd, _ = img.shape
    corners = img[[5, 5, h - 6, h - 6], [5, wd - 6, 5, wd - 6]].astype(int)
    assert (np.abs(corners - corners[0]).max() < 30)


def test_screenshot_command_offscreen(tmp_path):
    out = tmp_path / "shot.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PALPATE_SETTINGS=str(tmp_path / "s.ini"))
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, "-m", "app", "screenshot", "--source", "sim:liver-with-tumour",
                           "--after", "1.5", "--out", str(out), "--json", "--camera", "top"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr[-2000:]
    info = json.loads(proc.stdout)
    assert info["platform"] == "offscreen" and info["state"] == "streaming"
    img = image_array(QtGui.QImage(str(out)))
    assert img.shape == (800, 1280, 3)
    view = img[100:500, 450:850]
    assert view.std() > 10, "the 3D view is blank in the screenshot"


def test_screenshot_bad_arguments_are_one_line(tmp_path):
    for args, needle in ((["--source", "nope", "--out", str(tmp_path / "a.png")], "--source"),
                         (["--out", str(tmp_path / "a.jpg")], ".png"),
                         (["--source", "log:" + str(tmp_path / "none.mcap"), "--out", str(tmp_path / "a.png")],
                          "none.mcap")):
        env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PALPATE_SETTINGS=str(tmp_path / "s.ini"))
        env.pop("DISPLAY", None)
        proc = subprocess.run([sys.executable, "-m", "app", "screenshot", *args], capture_output=True,
                              text=True, timeout=120, env=env, cwd=Path(__file__).parents[2])
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.strip().splitlines() if needle in ln]
        assert lines and "Traceback" not in proc.stderr, proc.stderr
