"""Starting Qt for the ``gui`` and ``screenshot`` commands: platform, settings, the window.

Imported only inside those commands' handlers, so ``palpate --help`` and the
headless commands never load Qt or VTK.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

SETTINGS_ENV = "PALPATE_SETTINGS"  # an INI file to use instead of the user's settings (tests, demos)


def choose_platform(headless: bool) -> str:
    """Pick Qt's platform before the QApplication exists.

    A screenshot needs no screen: with a display (a desktop or Xvfb) Qt's own
    platform is used; without one, ``offscreen`` with VTK's offscreen window
    (HEADLESS.md), and DISPLAY is dropped because offscreen with DISPLAY set dies
    on X errors. A window on screen with no display is a user error.
    """
    plat = os.environ.get("QT_QPA_PLATFORM", "")
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if plat == "offscreen" or (headless and not has_display and not plat):
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
        os.environ.pop("DISPLAY", None)
        return "offscreen"
    if not has_display and not plat and sys.platform.startswith("linux"):
        raise OSError("no display: run under a desktop or xvfb-run, or use 'palpate screenshot' for a picture")
    return plat or "default"


def make_settings(read_only: bool = False):
    """The user's settings (or ``$PALPATE_SETTINGS``); ``read_only``: read them, never write them."""
    from PySide6 import QtCore
    path = os.environ.get(SETTINGS_ENV)
    if path:
        store = QtCore.QSettings(str(Path(path)), QtCore.QSettings.Format.IniFormat)
    else:
        store = QtCore.QSettings("Palpate", "palpate")
    return ReadOnlySettings(store) if read_only else store


class ReadOnlySettings:
    """Settings read from a store, changed in memory only: a headless command (``screenshot``)
    shows what it was asked to without changing what the window opens with next time."""

    def __init__(self, store) -> None:
        self._store = store
        self._changed: dict = {}

    def value(self, key: str, default=None):
        return self._changed[key] if key in self._changed else self._store.value(key, default)

    def setValue(self, key: str, value) -> None:  # noqa: N802 - QSettings' name
        self._changed[key] = value

    def sync(self) -> None:
        """Nothing is written."""


def application():
    from PySide6 import QtWidgets
    app = QtWidgets.QApplication.instance()
    if app is None:
        from app.allocator import limit_arenas

        limit_arenas()  # (a window made without the command line, as the soak does: app/allocator.py)
        app = QtWidgets.QApplication([sys.argv[0], "-style", "Fusion"])
        app.setApplicationName("palpate")
        app.setOrganizationName("Palpate")
    return app


def build_window(source: str | None, mode: str | None, audio: bool = True,
                 audio_off_reason: str = "--no-audio", read_only_settings: bool = False, **files):
    """The window; ``files``: Backend's ``device_file`` and ``calibration`` (None: the shipped ones)."""
    from app.backend import Backend
    from app.window import MainWindow
    return MainWindow(Backend(**files), make_settings(read_only_settings), mode=mode, source_spec=source,
                      audio=audio, audio_off_reason=audio_off_reason)


def run_gui(source: str | None, mode: str | None, audio: bool, **files) -> int:
    choose_platform(headless=False)
    app = application()
    win = build_window(source, mode, audio, **files)
    if win.last_error:
        err = win.last_error
        win.shutdown()
        raise ValueError(err)
    import signal
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # close the window cleanly: a log closes
        signal.signal(sig, lambda *_: app.quit())
    win.show()
    rc = app.exec()
    win.shutdown()
    return int(rc)


def run_screenshot(source: str | None, mode: str | None, out: Path, after_s: float,
                   camera: str | None, colour: str | None, select: tuple[int, int] | None, **files) -> dict:
    """Open the window, stream for ``after_s`` seconds, save the composite picture to ``out``."""
    from PySide6 import QtCore

    from devices.outpath import atomic_output
    platform = choose_platform(headless=True)
    app = application()
    win = build_window(source, mode, audio=False, audio_off_reason="a screenshot plays no sound",
                       read_only_settings=True, **files)
    if win.last_error:
        err = win.last_error
        win.shutdown()
        raise ValueError(err)
    if colour:
        win.parameters.set("colour_mode", colour)
    if camera:
        win.view.set_camera(camera)
    win.show()
    result: dict = {}

    def select_now():
        if select is not None and win.session is not None:
            win._act(lambda: win.select_taxel(select))

    def shoot():
        try:
            info = win.session.info if win.session is not None else None
            if win.session is None or win.last_error:
                result["error"] = win.last_error or f"{source}: the source did not start"
                return
            if select is not None and info is not None and not (
                    select[0] < info.rows and select[1] < info.cols):
                result["error"] = (f"--select {select[0]},{select[1]}: outside the "
                                   f"{info.rows}x{info.cols} array")
                return
            img = win.grab_composite()
            try:
                with atomic_output(out, overwrite=True) as tmp:
                    if not img.save(str(tmp), "PNG"):
                        raise OSError(f"{out}: could not write the PNG")
            except OSError as exc:
                result["error"] = str(exc)
            else:
                result.update(out=str(out), width=img.width(), height=img.height(), platform=platform,
                              state=win.session.state.value if win.session else "none",
                              audio=win.audio.status())
                if select is not None:  # what the selected-taxel panel says, as shown
                    result["selected_taxel"] = {k: lab.text() for k, lab in win.taxel_panel.labels.items()}
        finally:
            app.quit()

    QtCore.QTimer.singleShot(int(max(after_s, 0.0) * 500), select_now)
    QtCore.QTimer.singleShot(int(max(after_s, 0.0) * 1000), shoot)
    app.exec()
    win.shutdown()
    if "error" in result:
        raise ValueError(result["error"])
    return result
