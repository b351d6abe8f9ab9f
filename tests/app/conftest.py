"""Fixtures for the window's tests: temporary settings, a fake backend, and a leak check.

The leak check (pyvistaqt's idea) fails any test that leaves a Palpate window
open or a jaw view's VTK render window un-finalised.
"""

from __future__ import annotations

import gc
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(autouse=True)
def _temp_settings(tmp_path, monkeypatch):
    monkeypatch.setenv("PALPATE_SETTINGS", str(tmp_path / "settings.ini"))
    monkeypatch.setenv("PALPATE_RAISE_GUI_ERRORS", "1")
    yield tmp_path / "settings.ini"


@pytest.fixture(autouse=True)
def _no_leaks(request):
    """Fail a test that leaks a window or a VTK render window."""
    if "qapp" not in request.fixturenames and "qtbot" not in request.fixturenames:
        yield
        return
    from app.jaw_view import JawView
    before = set(JawView.live_views)
    yield
    from PySide6 import QtWidgets
    QtWidgets.QApplication.processEvents()
    gc.collect()
    leaked_views = [v for v in JawView.live_views if v not in before and not v._closed]
    leaked_windows = [w for w in QtWidgets.QApplication.topLevelWidgets()
                      if w.isVisible() and w.objectName() != "qt_test_keep"]
    for v in leaked_views:
        v.close_view()
    for w in leaked_windows:
        w.close()
    assert not leaked_views, f"{len(leaked_views)} jaw view(s) left with a live VTK render window"
    assert not leaked_windows, f"windows left open: {[type(w).__name__ for w in leaked_windows]}"


@pytest.fixture
def settings(tmp_path):
    from app.qtapp import make_settings
    return make_settings()


@pytest.fixture
def fake_backend():
    from fakes import FakeBackend
    return FakeBackend()


@pytest.fixture
def make_window(qtbot, settings):
    from PySide6 import QtWidgets

    from app.window import MainWindow

    def make(backend, mode=None, source=None, audio=False):
        w = MainWindow(backend, settings, mode=mode, source_spec=source, audio=audio)
        qtbot.addWidget(w, before_close_func=lambda w: w.shutdown())
        w.show()
        qtbot.waitExposed(w)
        w.activateWindow()
        qtbot.waitUntil(lambda: QtWidgets.QApplication.activeWindow() is w, timeout=2000)
        return w
    return make


def pytest_configure(config):
    os.environ.setdefault("QT_QPA_PLATFORM", "xcb" if os.environ.get("DISPLAY") else "offscreen")
