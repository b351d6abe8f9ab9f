"""The main window: a thin shell around the jaw view that swaps one mode panel at a time.

What is open and what follows from the settings is ``WindowLogic`` (Qt-free);
each mode is a Logic and a panel that binds to it (``app/modes``); the settings
are declared parameters (``app/parameters``) whose widgets ``ParameterForm``
builds. The shell owns the shared views (jaw, plot, gauge, taxel, alerts,
status), the mode switch and keys, and one QTimer on the GUI thread
(ARCHITECTURE.md, PlotJuggler): each tick polls the session, stages the newest
map and draws once. User actions go through ``_act``, which shows the error to
the person and re-raises under test (3D Slicer's pattern). Nothing renders
after ``close()``.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import shiboken6
from PySide6 import QtCore, QtGui, QtWidgets

from app.audio import AudioOutput
from app.backend import Opened
from app.choices import CAMERAS, MODES
from app.jaw_view import JawView
from app.modes.monitor import MonitorLogic
from app.modes.monitor_panel import MonitorPanel
from app.modes.panel import ModePanel
from app.modes.review import ReviewLogic
from app.modes.review_panel import ReviewPanel
from app.modes.training import TrainingLogic
from app.modes.training_panel import TrainingPanel
from app.panels import AlertsPanel, ForceGauge, StatusLine, TaxelPanel, TimePlot, contact_text
from app.parameter_form import ParameterForm
from app.parameters import Parameters
from app.session import Session
from app.window_logic import WindowLogic
from devices.types import SourceState, SourceStats

TICK_MS = 16  # poll at 60 Hz; the view still draws only when a new map arrives
RAISE_ERRORS_ENV = "PALPATE_RAISE_GUI_ERRORS"  # tests set it: errors shown AND raised
NO_DATA_REASONS = {SourceState.CONNECTING: "connecting\u2026", SourceState.STALLED: "no data: sensor stalled",
                   SourceState.DISCONNECTED: "no data: sensor lost", SourceState.STOPPED: "stopped"}


class MainWindow(QtWidgets.QMainWindow):
    """Palpate's window. ``backend`` opens sources and makes pipelines; ``settings`` is a QSettings."""

    def __init__(self, backend, settings: QtCore.QSettings, mode: str | None = None,
                 source_spec: str | None = None, audio: bool = True,
                 audio_off_reason: str = "--no-audio") -> None:
        super().__init__()
        self.setWindowTitle("Palpate - tactile feedback (research software, not a medical device)")
        self.parameters = Parameters(settings)
        self.logic = WindowLogic(backend, self.parameters)
        self.last_error = ""
        self.cues_heard: list[str] = []  # sounds of the cues played lately, newest last (status and tests)
        self._closing = False
        self._no_frames_alarm: str | None = None  # shown in the view while the source delivers nothing
        self._synth = backend.make_synth()
        self._last_audio_t = time.monotonic()
        self.audio = AudioOutput()
        if audio:
            self.audio.start()
        else:
            self.audio.message = f"audio off ({audio_off_reason})"
        names, ranges = backend.classes()
        self._build(names, ranges)
        self.logic.on_attach(self._attached)
        self.timer = QtCore.QTimer(self)
        self.timer.setInterval(TICK_MS)
        self.timer.timeout.connect(self.tick)
        if source_spec:
            self._act(lambda: self.open_source(source_spec))
        if mode:
            self._act(lambda: self.set_mode(mode))
        self.timer.start()

    # construction
    def _build(self, names, ranges) -> None:
        self.view = JawView(self, names, ranges)
        self.view.taxelPicked.connect(lambda r, c: self._act(lambda: self.select_taxel((r, c))))
        self.plot = TimePlot()
        centre = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        # the sensor's warnings (its calibration, a gain that moved: app/sensor_watch.py) above the jaw
        self.sensor_banner = QtWidgets.QLabel()
        self.sensor_banner.setWordWrap(True)
        self.sensor_banner.setStyleSheet("QLabel { background: #f5b041; color: black; padding: 3px; }")
        self.sensor_banner.hide()
        jaw = QtWidgets.QWidget()
        jl = QtWidgets.QVBoxLayout(jaw)
        jl.setContentsMargins(0, 0, 0, 0)
        jl.setSpacing(0)
        jl.addWidget(self.sensor_banner)
        jl.addWidget(self.view, 1)
        centre.addWidget(jaw)
        centre.addWidget(self.plot)
        centre.setStretchFactor(0, 4)
        centre.setStretchFactor(1, 1)
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        split.addWidget(self._build_modes())
        split.addWidget(centre)
        split.addWidget(self._build_right(names))
        split.setStretchFactor(1, 1)
        split.setSizes([320, 640, 320])
        split.setChildrenCollapsible(False)
        self.setCentralWidget(split)
        self.status = StatusLine()
        self.statusBar().addWidget(self.status, 1)
        keys = {"Space": lambda: self.panel.key_space(),
                "Left": lambda: self.panel.key_step(-1, False), "Right": lambda: self.panel.key_step(1, False),
                "Shift+Left": lambda: self.panel.key_step(-1, True),
                "Shift+Right": lambda: self.panel.key_step(1, True),
                "Up": lambda: self.panel.key_move_y(1, False), "Down": lambda: self.panel.key_move_y(-1, False),
                "Shift+Up": lambda: self.panel.key_move_y(1, True),
                "Shift+Down": lambda: self.panel.key_move_y(-1, True)}
        for key, fn in keys.items():
            sc = QtGui.QShortcut(QtGui.QKeySequence(key), self)
            sc.setContext(QtCore.Qt.ShortcutContext.WindowShortcut)
            sc.activated.connect(lambda fn=fn: self._act(fn))
        p = self.parameters
        p.observe("colour_mode", self.view.set_colour_mode)
        p.observe("overforce_threshold_n", self.gauge.set_threshold)
        p.observe("volume", self.audio.set_volume)
        p.observe("muted", self.audio.set_muted)
        p.observe("mode", self._show_mode)
        self.resize(1280, 800)

    def _build_modes(self) -> QtWidgets.QWidget:
        """Left: the mode switch over one panel per mode (``self.panels``)."""
        left = QtWidgets.QWidget()
        ll = QtWidgets.QVBoxLayout(left)
        ll.setContentsMargins(4, 4, 4, 4)
        self.training = TrainingPanel(TrainingLogic(self.logic), self._act)
        self.monitor = MonitorPanel(MonitorLogic(self.logic), self._act)
        self.review = ReviewPanel(ReviewLogic(self.logic), self._act)
        self.panels: dict[str, ModePanel] = {p.mode: p for p in (self.training, self.monitor, self.review)}
        self.mode_buttons: dict[str, QtWidgets.QPushButton] = {}
        row = QtWidgets.QHBoxLayout()
        group = QtWidgets.QButtonGroup(self)
        self.stack = QtWidgets.QStackedWidget()
        for m in MODES:
            b = QtWidgets.QPushButton(m.capitalize())
            b.setCheckable(True)
            group.addButton(b)
            b.clicked.connect(lambda _=False, m=m: self._act(lambda: self.set_mode(m)))
            row.addWidget(b)
            self.mode_buttons[m] = b
            self.stack.addWidget(self.panels[m])
        ll.addLayout(row)
        ll.addWidget(self.stack, 1)
        left.setMinimumWidth(290)
        left.setMaximumWidth(330)
        return left

    def _build_right(self, names) -> QtWidgets.QWidget:
        """Right: gauge, selected taxel, alerts, and the View and sound settings."""
        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(4, 4, 4, 4)
        self.gauge = ForceGauge(threshold_n=self.parameters["overforce_threshold_n"])
        rl.addWidget(self.gauge)
        self.contact_label = QtWidgets.QLabel(contact_text(None))
        self.contact_label.setWordWrap(True)
        rl.addWidget(self.contact_label)
        self.taxel_panel = TaxelPanel(class_names=names)
        rl.addWidget(self.taxel_panel)
        self.alerts = AlertsPanel()
        rl.addWidget(self.alerts)
        box = QtWidgets.QGroupBox("View and sound")
        bl = QtWidgets.QVBoxLayout(box)
        self.settings_form = ParameterForm(self.parameters, "view", self._act)
        bl.addWidget(self.settings_form)
        cams = QtWidgets.QHBoxLayout()
        cams.addWidget(QtWidgets.QLabel("Camera:"))
        for preset in CAMERAS:
            b = QtWidgets.QPushButton(preset)
            b.clicked.connect(lambda _=False, p=preset: self._act(lambda: self.view.set_camera(p)))
            cams.addWidget(b)
        bl.addLayout(cams)
        self.audio_label = QtWidgets.QLabel(self.audio.status())
        self.audio_label.setWordWrap(True)
        bl.addWidget(self.audio_label)
        rl.addWidget(box)
        rl.addStretch(1)
        right.setMinimumWidth(290)
        right.setMaximumWidth(320)
        return right

    # error handling
    def _act(self, fn):
        """Run a user action; show any error in the status bar and a dialog-free label."""
        try:
            return fn()
        except (ValueError, OSError, ConnectionError, RuntimeError) as exc:
            text = " ".join(str(exc).split()) or type(exc).__name__
            self.last_error = text
            self.statusBar().showMessage(f"error: {text}", 8000)
            if os.environ.get(RAISE_ERRORS_ENV):
                raise
            return None

    # what is open
    @property
    def session(self) -> Session | None:
        return self.logic.session

    @property
    def mode(self) -> str:
        return self.parameters["mode"]

    @property
    def panel(self) -> ModePanel:
        return self.panels[self.mode]

    def open_source(self, spec: str) -> None:
        """Open ``sim:NAME``, ``serial:PATH`` or ``log:FILE``, stream it and show its mode."""
        opened = self.logic.open(spec)
        self.set_mode(opened.kind.mode)

    def _attached(self, opened: Opened | None) -> None:
        if opened is None:
            self.view.show_map(None, "disconnected")
        else:
            self.view.show_map(None, "connecting\u2026")
            self.view.set_title(opened.label)
        self.view.highlight(None)
        self.view.mark_dirty()
        for panel in self.panels.values():
            panel.show_context(opened)

    def set_mode(self, mode: str) -> None:
        self.parameters.set("mode", mode)

    def _show_mode(self, mode: str) -> None:
        self.stack.setCurrentIndex(MODES.index(mode))
        self.mode_buttons[mode].setChecked(True)
        self.panels[mode].shown()

    def select_taxel(self, taxel: tuple[int, int] | None) -> None:
        self.logic.select_taxel(taxel)
        self.view.highlight(taxel)
        self._update_panels()

    # the tick
    def tick(self) -> None:
        """Poll, stage, draw once. Never runs after close."""
        if self._closing or not shiboken6.isValid(self):
            return
        s = self.session
        changed = False
        if s is not None:
            try:
                changed = s.poll()
            except (ValueError, OSError, ConnectionError) as exc:
                self._source_failed(" ".join(str(exc).split()) or type(exc).__name__)
                return
            if s.pipeline_error:  # e.g. a device the device file does not describe
                self._source_failed(s.pipeline_error)
                return
            alarm = s.no_frames_alarm  # a source that never delivers is an alarm, not "connecting"
            if changed or alarm != self._no_frames_alarm:
                self._no_frames_alarm = alarm
                if s.live:
                    self.view.show_map(s.latest)
                else:
                    self.view.show_map(None, f"no data: {alarm}" if alarm
                                       else NO_DATA_REASONS.get(s.state, "no data"))
                changed = True
            if s.error:
                self.statusBar().showMessage(s.error, 10000)
                s.error = ""
            self._play_audio(s)
        self._update_panels(changed)
        # a map that looks as the one on screen needs no render: it is shown as it stands
        if (self.view.render() or self.view.up_to_date) and s is not None and changed:
            s.note_rendered()

    def _source_failed(self, text: str) -> None:
        """Say why once, stop the source (its recording closes), show no data."""
        self.last_error = text
        self.statusBar().showMessage(f"error: {text}", 15000)
        self.logic.detach()
        self.view.show_map(None, "no data: source stopped (see the status bar)")
        self._update_panels(True)
        self.view.render()

    def _show_sensor_warnings(self, warnings: list[str]) -> None:
        """The newest two warnings about the sensor in the banner over the jaw (hidden when there are none)."""
        text = "\n".join(f"warning: {w}" for w in warnings[-2:])
        if text != self.sensor_banner.text():
            self.sensor_banner.setText(text)
            self.sensor_banner.setVisible(bool(text))

    def _play_audio(self, s: Session) -> None:
        now = time.monotonic()
        dt = min(now - self._last_audio_t, 0.25)
        self._last_audio_t = now
        cues = s.take_cues()
        self.audio.poll()
        if cues:
            self.audio.cues_played += len(cues)
            self.cues_heard.extend(c.sound for c in cues)
            del self.cues_heard[:-50]
        if not self.audio.available:
            return
        tone = s.latest.tone if s.latest is not None and s.live else None
        n = int(dt * self.audio.sample_rate_hz)
        pcm = self._synth(cues, tone, n)
        if len(pcm):
            self.audio.write(pcm)

    def _update_panels(self, changed: bool = True) -> None:
        """Bind the shared panels to the session; the map-driven ones only when there is a new map."""
        s = self.session
        tmap = s.latest if s is not None else None
        live = s is not None and s.live
        if changed:
            self.gauge.set_force(tmap.grasp_force_n if (live and tmap is not None) else float("nan"))
            self.contact_label.setText(contact_text(tmap if live else None))
            self.taxel_panel.show_taxel(tmap if live else None, s.selected if s is not None else None)
            self.plot.force_only = tmap is not None and tmap.force_only
        if s is not None:
            if changed:
                t, f, r = s.history.series(s.selected)
                self.plot.set_series(t, f, r, self.gauge.threshold_n)
                self.alerts.show_alerts(s.active_alerts, s.alert_log)
            self._show_sensor_warnings(s.warnings)
            fault = None if s.latest is None else s.latest.sensor_fault
            self.status.show_status(s.label, s.state, s.stats, s.rates.source_fps, s.rates.render_fps,
                                    s.rates.latency_ms, self.audio.status(), self.logic.publishing_text(),
                                    alarm=s.no_frames_alarm,
                                    masked=0 if fault is None else int(np.count_nonzero(fault)))
        else:
            self._show_sensor_warnings([])
            self.status.show_status("no source", SourceState.STOPPED, SourceStats(), 0.0, 0.0,
                                    math.nan, self.audio.status())
        for panel in self.panels.values():
            panel.refresh()
        audio = self.audio.status()
        if audio != self.audio_label.text():
            self.audio_label.setText(audio)

    # screenshots
    def grab_composite(self) -> QtGui.QImage:
        """The whole window with the VTK picture painted in (QWidget.grab() leaves VTK black)."""
        self.tick()
        img = self.grab().toImage()
        vtk_img = self.view.grab_image()
        pos = self.view.vtk_widget.mapTo(self, QtCore.QPoint(0, 0))
        size = self.view.vtk_widget.size()
        p = QtGui.QPainter(img)
        p.drawImage(QtCore.QRect(pos, size), vtk_img)
        p.end()
        return img

    # close
    def closeEvent(self, event) -> None:
        self.shutdown()
        super().closeEvent(event)

    def shutdown(self) -> None:
        """Stop the timer and the source, finalise VTK. Idempotent."""
        if self._closing:
            return
        self._closing = True
        self.timer.stop()
        self.logic.detach()
        self.audio.stop()
        self.view.close_view()
        self.parameters.sync()


def image_array(img: QtGui.QImage) -> np.ndarray:
    """(h, w, 3) uint8 copy of a QImage."""
    img = img.convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    buf = np.frombuffer(img.constBits(), np.uint8, count=img.bytesPerLine() * h).reshape(h, img.bytesPerLine())
    return buf[:, : 3 * w].reshape(h, w, 3).copy()
