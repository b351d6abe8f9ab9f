"""The main window: the jaw view, its panels and the three modes, bound to a Session.

One QTimer drives everything on the GUI thread (ARCHITECTURE.md, PlotJuggler):
each tick polls the session, stages the newest map and draws once. User actions
go through ``_act``, which shows the error to the person and re-raises under
test (3D Slicer's pattern). Nothing renders after ``close()``.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import shiboken6
from PySide6 import QtCore, QtGui, QtWidgets

from app.audio import AudioOutput
from app.jaw_view import JawView
from app.modes import MonitorPanel, ReviewPanel, TrainingPanel
from app.panels import AlertsPanel, ForceGauge, StatusLine, TaxelPanel, TimePlot
from app.session import Session

MODES = ("training", "monitor", "review")
TICK_MS = 16  # poll at 60 Hz; the view still draws only when a new map arrives
RAISE_ERRORS_ENV = "PALPATE_RAISE_GUI_ERRORS"  # tests set it: errors shown AND raised


class MainWindow(QtWidgets.QMainWindow):
    """Palpate's window. ``backend`` opens sources and makes pipelines; ``settings`` is a QSettings."""

    def __init__(self, backend, settings: QtCore.QSettings, mode: str | None = None,
                 source_spec: str | None = None, audio: bool = True) -> None:
        super().__init__()
        self.backend = backend
        self.settings = settings
        self.setWindowTitle("Palpate - tactile feedback (research software, not a medical device)")
        self.session: Session | None = None
        self.opened = None  # what backend.open returned: source, label, replay, training
        self.last_error = ""
        self._mismatch_shown: str | None = None
        self.cues_heard: list[str] = []  # sounds of the cues played lately, newest last (status and tests)
        self._closing = False
        self._synth = backend.make_synth()
        self._last_audio_t = time.monotonic()
        names, ranges = backend.classes()
        self.class_names = names
        self._build(names, ranges)
        self.audio = AudioOutput()
        if audio:
            self.audio.start()
        else:
            self.audio.message = "audio off (--no-audio)"
        self._load_settings()
        self.audio_label.setText(self.audio.status())
        self.timer = QtCore.QTimer(self)
        self.timer.setInterval(TICK_MS)
        self.timer.timeout.connect(self.tick)
        self.set_mode(mode or str(self.settings.value("mode", "training")))
        if source_spec:
            self._act(lambda: self.open_source(source_spec))
        self.timer.start()

    # construction
    def _build(self, names, ranges) -> None:
        self.view = JawView(self, names, ranges)
        self.view.taxelPicked.connect(lambda r, c: self._act(lambda: self.select_taxel((r, c))))
        self.plot = TimePlot()
        centre = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        centre.addWidget(self.view)
        centre.addWidget(self.plot)
        centre.setStretchFactor(0, 4)
        centre.setStretchFactor(1, 1)
        # left: mode switch and mode panels
        left = QtWidgets.QWidget()
        ll = QtWidgets.QVBoxLayout(left)
        ll.setContentsMargins(4, 4, 4, 4)
        self.mode_buttons: dict[str, QtWidgets.QPushButton] = {}
        row = QtWidgets.QHBoxLayout()
        group = QtWidgets.QButtonGroup(self)
        for m in MODES:
            b = QtWidgets.QPushButton(m.capitalize())
            b.setCheckable(True)
            group.addButton(b)
            b.clicked.connect(lambda _=False, m=m: self._act(lambda: self.set_mode(m)))
            row.addWidget(b)
            self.mode_buttons[m] = b
        ll.addLayout(row)
        self.stack = QtWidgets.QStackedWidget()
        self.training = TrainingPanel()
        self.monitor = MonitorPanel()
        self.review = ReviewPanel()
        for w in (self.training, self.monitor, self.review):
            self.stack.addWidget(w)
        ll.addWidget(self.stack, 1)
        left.setMinimumWidth(290)
        left.setMaximumWidth(330)
        # right: gauge, taxel, alerts, view and audio controls
        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(4, 4, 4, 4)
        self.gauge = ForceGauge(threshold_n=self.backend.overforce_threshold_n)
        rl.addWidget(self.gauge)
        self.taxel_panel = TaxelPanel(class_names=names)
        rl.addWidget(self.taxel_panel)
        self.alerts = AlertsPanel()
        rl.addWidget(self.alerts)
        box = QtWidgets.QGroupBox("View and sound")
        form = QtWidgets.QFormLayout(box)
        self.colour_mode = QtWidgets.QComboBox()
        self.colour_mode.addItem("softness class", "class")
        self.colour_mode.addItem("modulus (log kPa)", "modulus")
        form.addRow("Colour:", self.colour_mode)
        cams = QtWidgets.QHBoxLayout()
        for preset in ("top", "side", "iso"):
            b = QtWidgets.QPushButton(preset)
            b.clicked.connect(lambda _=False, p=preset: self._act(lambda: self._camera(p)))
            cams.addWidget(b)
        form.addRow("Camera:", cams)
        self.threshold = QtWidgets.QDoubleSpinBox()
        self.threshold.setRange(1.0, 500.0)
        self.threshold.setSuffix(" N")
        self.threshold.setValue(self.backend.overforce_threshold_n)
        form.addRow("Overforce:", self.threshold)
        self.mute = QtWidgets.QCheckBox("mute")
        self.volume = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.volume.setRange(0, 100)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.mute)
        row.addWidget(self.volume, 1)
        form.addRow("Sound:", row)
        self.audio_label = QtWidgets.QLabel("")
        self.audio_label.setWordWrap(True)
        form.addRow(self.audio_label)
        rl.addWidget(box)
        rl.addStretch(1)
        right.setMinimumWidth(290)
        right.setMaximumWidth(320)
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        split.addWidget(left)
        split.addWidget(centre)
        split.addWidget(right)
        split.setStretchFactor(1, 1)
        split.setSizes([320, 640, 320])
        split.setChildrenCollapsible(False)
        self.setCentralWidget(split)
        self.status = StatusLine()
        self.statusBar().addWidget(self.status, 1)
        # wiring
        self.colour_mode.currentIndexChanged.connect(
            lambda _i: self._act(lambda: self.set_colour_mode(self.colour_mode.currentData())))
        self.threshold.valueChanged.connect(lambda v: self._act(lambda: self.set_threshold(v)))
        self.mute.toggled.connect(lambda on: self._act(lambda: self.set_muted(on)))
        self.volume.valueChanged.connect(lambda v: self._act(lambda: self.set_volume(v / 100.0)))
        t = self.training
        for name, _desc in self.backend.scenarios():
            t.scenario.addItem(name, name)
        t.start.clicked.connect(lambda: self._act(lambda: self.start_training(t.scenario.currentData())))
        t.tissue.moved.connect(lambda x, y: self._act(lambda: self.move_grasper(x, y)))
        t.tissue.marked.connect(lambda x, y: self._act(lambda: self.mark(x, y)))
        t.mark.clicked.connect(lambda: self._act(lambda: self.mark(*t.tissue.position_mm)))
        t.clear.clicked.connect(lambda: self._act(self.clear_marks))
        t.reveal.clicked.connect(lambda: self._act(self.reveal))
        m = self.monitor
        m.refresh.clicked.connect(lambda: self._act(self.refresh_ports))
        m.connect_btn.clicked.connect(lambda: self._act(lambda: self.connect_port(m.port.currentText())))
        m.disconnect_btn.clicked.connect(lambda: self._act(self.disconnect))
        m.record.clicked.connect(lambda on: self._act(lambda: self.set_recording(on)))
        m.marker.clicked.connect(lambda: self._act(lambda: self.add_marker(m.marker_text.text())))
        m.marker_text.returnPressed.connect(lambda: self._act(lambda: self.add_marker(m.marker_text.text())))
        r = self.review
        r.open.clicked.connect(lambda: self._act(self._open_log_dialog))
        r.play.clicked.connect(lambda on: self._act(lambda: self.play(on)))
        r.step_back.clicked.connect(lambda: self._act(lambda: self.step(-1)))
        r.step_fwd.clicked.connect(lambda: self._act(lambda: self.step(1)))
        r.speed.currentIndexChanged.connect(lambda _i: self._act(lambda: self.set_speed(r.speed.currentData())))
        r.loop.toggled.connect(lambda on: self._act(lambda: self.set_loop(on)))
        r.timeline.seek.connect(lambda t_s: self._act(lambda: self.seek(t_s)))
        r.events.itemDoubleClicked.connect(lambda it: self._act(lambda: self.seek(it.data(QtCore.Qt.ItemDataRole.UserRole))))
        for key, fn in (("Space", self._key_space), ("Left", lambda: self._key_step(-1, False)),
                        ("Right", lambda: self._key_step(1, False)),
                        ("Shift+Left", lambda: self._key_step(-1, True)),
                        ("Shift+Right", lambda: self._key_step(1, True)),
                        ("Up", lambda: self._key_move_y(1, False)), ("Down", lambda: self._key_move_y(-1, False)),
                        ("Shift+Up", lambda: self._key_move_y(1, True)),
                        ("Shift+Down", lambda: self._key_move_y(-1, True))):
            sc = QtGui.QShortcut(QtGui.QKeySequence(key), self)
            sc.setContext(QtCore.Qt.ShortcutContext.WindowShortcut)
            sc.activated.connect(lambda fn=fn: self._act(fn))
        self.resize(1280, 800)

    # settings
    def _load_settings(self) -> None:
        s = self.settings
        mode = str(s.value("colour_mode", "class"))
        i = self.colour_mode.findData(mode)
        if i >= 0:
            self.colour_mode.setCurrentIndex(i)
            self.view.set_colour_mode(mode)
        try:
            thr = float(s.value("overforce_threshold_n", self.backend.overforce_threshold_n))
        except (TypeError, ValueError):
            thr = self.backend.overforce_threshold_n
        self.threshold.setValue(thr)
        self.gauge.set_threshold(self.threshold.value())
        try:
            vol = float(s.value("volume", 0.6))
        except (TypeError, ValueError):
            vol = 0.6
        self.volume.setValue(int(round(min(max(vol, 0.0), 1.0) * 100)))
        self.audio.set_volume(self.volume.value() / 100.0)
        muted = str(s.value("muted", "false")).lower() == "true"
        self.mute.setChecked(muted)
        self.audio.set_muted(muted)
        self.refresh_ports()
        last = str(s.value("last_port", ""))
        if last:
            self.monitor.port.setEditText(last)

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

    # sources
    def open_source(self, spec: str) -> None:
        """Open ``sim:NAME``, ``serial:PATH`` or ``log:FILE`` and start streaming it."""
        opened = self.backend.open(spec)
        self._attach(opened)
        kind = opened.kind
        self.set_mode({"sim": "training", "serial": "monitor", "log": "review"}[kind])

    def _attach(self, opened) -> None:
        self._detach()
        self.opened = opened
        self.session = Session(opened.source, self.backend.make_pipeline, label=opened.label)
        self.session.start()
        self._show_training_context(opened)
        self._show_review_context(opened)
        if opened.kind == "serial":
            path = opened.label.removeprefix("serial ")
            self.monitor.port.setEditText(path)
            self.monitor.info.setText(f"connected to {path}")
        else:
            self.monitor.info.setText(f"no port connected: {opened.label} is open")
        self.view.show_map(None, "connecting\u2026")
        self.view.set_title(opened.label)
        self.view.highlight(None)

    def _show_training_context(self, opened) -> None:
        """The tissue of the open source: a scenario, a freely explored tissue, a simulated log, or none."""
        t = self.training
        tr = opened.training
        tissue = tr if tr is not None else (opened.replay.tissue if opened.replay is not None else None)
        if tissue is not None:
            t.tissue.set_patch(tissue.size_mm, tissue.footprint_mm, tissue.position_mm)
            t.description.setText(tissue.description)
        else:
            t.description.setText(f"{opened.label} is no simulation: there is no tissue to show.")
        i = t.scenario.findData(tr.scenario) if tr is not None and tr.scenario else -1
        t.scenario.setCurrentIndex(i)
        t.scenario.setPlaceholderText(f"tissue: {tissue.name}" if tissue is not None and i < 0 else "(none)")
        if tr is not None:
            t.score.setText("Find the hidden inclusions, mark them, then reveal." if tr.scenario
                            else "Explore; reveal shows the inclusions.")
        else:
            t.score.setText("")

    def _show_review_context(self, opened) -> None:
        """The log that is open, or what streams instead."""
        r = self.review
        rp = opened.replay
        r.events.clear()
        if rp is None:
            r.path.setText(f"not a log: {opened.label} streams live; open a log to review")
            r.timeline.set_log(0.0, [], [])
            return
        r.path.setText(opened.label)
        r.timeline.set_log(rp.duration_s, rp.markers, rp.alerts)
        for t, text in sorted(list(rp.markers) + [(t, "alert: " + a) for t, a in rp.alerts]):
            it = QtWidgets.QListWidgetItem(f"{t:8.2f} s  {text}")
            it.setData(QtCore.Qt.ItemDataRole.UserRole, float(t))
            r.events.addItem(it)
        r.play.setChecked(rp.playing)
        r.play.setText("Pause" if rp.playing else "\u25b6 Play")
        r.set_speed(rp.speed)

    def _detach(self) -> None:
        if self.session is not None:
            self.session.stop()
        self.session = None
        self.opened = None

    def connect_port(self, path: str) -> None:
        path = path.strip()
        if not path:
            raise ValueError("no serial port: pick one from the list or type a path (an emulator's --link)")
        self._attach(self.backend.open(f"serial:{path}"))
        self.settings.setValue("last_port", path)

    def disconnect(self) -> None:
        if self.session is not None and self.session.recorder is not None:
            self.set_recording(False)
        self._detach()
        self.view.show_map(None, "disconnected")
        self.view.mark_dirty()
        self.monitor.info.setText("disconnected")

    def refresh_ports(self) -> None:
        combo = self.monitor.port
        text = combo.currentText()
        combo.clear()
        for path, desc in self.backend.list_ports():
            combo.addItem(f"{path}", path)
            combo.setItemData(combo.count() - 1, desc, QtCore.Qt.ItemDataRole.ToolTipRole)
        combo.setEditText(text)

    # recording
    def set_recording(self, on: bool) -> None:
        m = self.monitor
        try:
            if on:
                if self.session is None:
                    raise ValueError("nothing to record: connect to a port first")
                rec = self.backend.make_recorder(self.session)
                self.session.start_recording(rec)
                m.rec_label.setText(f"recording to {rec.path}")
            elif self.session is not None and self.session.recorder is not None:
                rec = self.session.stop_recording()
                m.rec_label.setText(f"saved {rec.path}")
        finally:
            recording = self.recording
            m.record.setChecked(recording)
            m.record.setText("\u25a0 Stop" if recording else "\u25cf Record")

    @property
    def recording(self) -> bool:
        return self.session is not None and self.session.recorder is not None

    def add_marker(self, text: str) -> None:
        if self.session is None:
            raise ValueError("not recording: connect and start a recording before adding a marker")
        self.session.add_marker(text.strip() or "marker")
        self.monitor.marker_text.clear()
        self.statusBar().showMessage(f"marker added: {text.strip() or 'marker'}", 3000)

    # training
    def start_training(self, name: str | None) -> None:
        if not name:
            raise ValueError("no training scenario chosen")
        self._attach(self.backend.open_scenario(name))
        self.set_mode("training")

    @property
    def trainer(self):
        return self.opened.training if self.opened is not None else None

    def _need_trainer(self):
        if self.trainer is None:
            raise ValueError("no training scenario running: pick one and press Start")
        return self.trainer

    def move_grasper(self, x_mm: float, y_mm: float) -> None:
        tr = self._need_trainer()
        tr.set_position(x_mm, y_mm)
        self.training.tissue.set_position(*tr.position_mm)

    def mark(self, x_mm: float, y_mm: float) -> None:
        tr = self._need_trainer()
        tr.mark(x_mm, y_mm)
        self.training.tissue.marks = list(tr.marks)
        self.training.tissue.update()

    def clear_marks(self) -> None:
        tr = self._need_trainer()
        tr.clear_marks()
        self.training.tissue.marks = []
        self.training.tissue.update()

    def reveal(self):
        tr = self._need_trainer()
        result = tr.reveal()
        self.training.tissue.truth = list(result.truth)
        self.training.tissue.update()
        self.training.score.setText(result.html)
        return result

    # review
    @property
    def replay(self):
        return self.opened.replay if self.opened is not None else None

    def _need_replay(self):
        if self.replay is None:
            raise ValueError("no log open: open a recording in Review mode first")
        return self.replay

    def open_log(self, path: str) -> None:
        self._attach(self.backend.open(f"log:{path}"))
        self.set_mode("review")

    def _open_log_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open a Palpate log", "", "Palpate logs (*.mcap);;All files (*)")
        if path:
            self.open_log(path)

    def play(self, on: bool) -> None:
        rp = self._need_replay()
        rp.play() if on else rp.pause()
        self.review.play.setChecked(rp.playing)
        self.review.play.setText("Pause" if rp.playing else "\u25b6 Play")

    def set_speed(self, speed: float) -> None:
        if not (isinstance(speed, (int, float)) and 0.1 <= speed <= 10.0):
            raise ValueError(f"replay speed must be 0.1x to 10x, got {speed!r}")
        self._need_replay().set_speed(float(speed))

    def step(self, frames: int) -> None:
        rp = self._need_replay()
        if rp.playing:
            self.play(False)
        rp.step(frames)

    def seek(self, t_s: float) -> None:
        rp = self._need_replay()
        rp.seek(min(max(float(t_s), 0.0), rp.duration_s))
        if self.session is not None:
            self.session.history.clear()
        self.review.timeline.set_position(rp.position_s)

    def set_loop(self, on: bool) -> None:
        rp = self._need_replay()
        rp.set_loop(on)
        if self.review.loop.isChecked() != on:
            self.review.loop.setChecked(on)

    def _key_move_y(self, direction: int, big: bool) -> None:
        if self.mode == "training" and self.trainer is not None:
            x, y = self.trainer.position_mm
            self.move_grasper(x, y + direction * (5.0 if big else 1.0))

    def _key_space(self) -> None:
        if self.mode == "review":
            self.play(not self._need_replay().playing)
        elif self.mode == "training" and self.trainer is not None:
            self.mark(*self.trainer.position_mm)

    def _key_step(self, direction: int, big: bool) -> None:
        if self.mode == "review":
            if big:
                self.seek(self._need_replay().position_s + direction * 1.0)
            else:
                self.step(direction)
        elif self.mode == "training" and self.trainer is not None:
            x, y = self.trainer.position_mm
            self.move_grasper(x + direction * (5.0 if big else 1.0), y)

    # view
    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        self.mode = mode
        self.stack.setCurrentIndex(MODES.index(mode))
        self.mode_buttons[mode].setChecked(True)
        self.settings.setValue("mode", mode)
        if mode == "training":
            self.training.tissue.setFocus()

    def set_colour_mode(self, mode: str) -> None:
        self.view.set_colour_mode(mode)
        self.settings.setValue("colour_mode", mode)
        i = self.colour_mode.findData(mode)
        if i != self.colour_mode.currentIndex():
            self.colour_mode.setCurrentIndex(i)

    def _camera(self, preset: str) -> None:
        self.view.set_camera(preset)

    def set_threshold(self, threshold_n: float) -> None:
        self.gauge.set_threshold(threshold_n)
        self.settings.setValue("overforce_threshold_n", float(threshold_n))
        self.backend.overforce_threshold_n = float(threshold_n)
        if self.session is not None and self.session.pipeline is not None:
            self.session.pipeline.set_overforce_threshold(float(threshold_n))

    def set_volume(self, volume: float) -> None:
        self.audio.set_volume(volume)
        self.settings.setValue("volume", float(volume))

    def set_muted(self, muted: bool) -> None:
        self.audio.set_muted(muted)
        self.settings.setValue("muted", bool(muted))

    def select_taxel(self, taxel: tuple[int, int] | None) -> None:
        if self.session is None:
            raise ValueError("no source open")
        self.session.select(taxel)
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
                # e.g. a device the device file does not describe: say so once, stop the source
                text = " ".join(str(exc).split()) or type(exc).__name__
                self.last_error = text
                self.statusBar().showMessage(f"error: {text}", 15000)
                self._detach()
                self.view.show_map(None, "no data: source stopped (see the status bar)")
                self._update_panels(True)
                self.view.render()
                return
            if changed:
                reason = {"connecting": "connecting\u2026", "stalled": "no data: sensor stalled",
                          "disconnected": "no data: sensor lost", "stopped": "stopped"}.get(s.state.value, "no data")
                if s.live:
                    self.view.show_map(s.latest)
                else:
                    self.view.show_map(None, reason)
            if s.error:
                self.statusBar().showMessage(s.error, 10000)
                s.error = ""
                self.set_recording(False)
            self._play_audio(s)
        self._update_panels(changed)
        if self.view.render() and s is not None and changed:
            s.note_rendered()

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
        if self._synth is None or not self.audio.available:
            return
        tone = s.latest.tone if s.latest is not None and s.live else None
        n = int(dt * self.audio.sample_rate_hz)
        pcm = self._synth(cues, tone, n)
        if pcm is not None and len(pcm):
            self.audio.write(pcm)

    def _update_panels(self, changed: bool = True) -> None:
        """Bind the panels to the session; the map-driven ones only when there is a new map."""
        s = self.session
        tmap = s.latest if s is not None else None
        live = s is not None and s.live
        if changed:
            self.gauge.set_force(tmap.grasp_force_n if (live and tmap is not None) else float("nan"))
            self.taxel_panel.show_taxel(tmap if live else None, s.selected if s is not None else None)
        if s is not None:
            mismatch = getattr(s.pipeline, "device_mismatch", None)
            if mismatch and self._mismatch_shown != mismatch:
                self._mismatch_shown = mismatch
                self.monitor.info.setText(f"warning: {mismatch}")
                self.statusBar().showMessage(f"warning: {mismatch}", 10000)
            if changed:
                t, f, r = s.history.series(s.selected)
                self.plot.set_series(t, f, r, self.gauge.threshold_n)
                self.alerts.show_alerts(s.active_alerts, s.alert_log)
            self.status.show_status(s.label, s.state, s.stats, s.rates.source_fps, s.rates.render_fps,
                                    s.rates.latency_ms, self.audio.status())
            rp = self.replay
            if rp is not None:
                self.review.timeline.set_position(rp.position_s)
                if self.review.play.isChecked() != rp.playing:
                    self.review.play.setChecked(rp.playing)
                    self.review.play.setText("Pause" if rp.playing else "\u25b6 Play")
        else:
            from devices.types import SourceState, SourceStats
            self.status.show_status("no source", SourceState.STOPPED, SourceStats(), 0.0, 0.0,
                                    math.nan, self.audio.status())
        self.audio_label.setText(self.audio.status())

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
        self._detach()
        self.audio.stop()
        self.view.close_view()
        self.settings.sync()


def pixel_rgb(img: QtGui.QImage, x: int, y: int) -> tuple[int, int, int]:
    c = img.pixelColor(x, y)
    return (c.red(), c.green(), c.blue())


def image_array(img: QtGui.QImage) -> np.ndarray:
    """(h, w, 3) uint8 copy of a QImage."""
    img = img.convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    buf = np.frombuffer(img.constBits(), np.uint8, count=img.bytesPerLine() * h).reshape(h, img.bytesPerLine())
    return buf[:, : 3 * w].reshape(h, w, 3).copy()
