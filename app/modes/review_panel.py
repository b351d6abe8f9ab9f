"""Review mode's panel: open a log; play / pause, speed, step, loop, the timeline and its events."""

from __future__ import annotations

import math

from PySide6 import QtCore, QtWidgets

from app.backend import Opened
from app.modes.library_list import LibraryList
from app.modes.panel import ModePanel, button
from app.modes.review import SPEEDS, ReviewLogic
from app.modes.timeline import Timeline


class ReviewPanel(ModePanel):
    mode = "review"

    def __init__(self, logic: ReviewLogic, act, parent=None) -> None:
        super().__init__(logic, act, parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.open = button("Open log\u2026")
        self.path = QtWidgets.QLabel("no log open")
        self.path.setWordWrap(True)
        row.addWidget(self.open)
        row.addWidget(self.path, 1)
        lay.addLayout(row)
        self.library = LibraryList()
        lay.addWidget(self.library)
        lay.addWidget(self.form)
        self.timeline = Timeline()
        lay.addWidget(self.timeline)
        row = QtWidgets.QHBoxLayout()
        self.step_back = button("\u25c0 Step", "step back one frame (Left; Shift+Left: 1 s)")
        self.play = button("\u25b6 Play", "play / pause (Space)")
        self.play.setCheckable(True)
        self.step_fwd = button("Step \u25b6", "step forward one frame (Right; Shift+Right: 1 s)")
        for b in (self.step_back, self.play, self.step_fwd):
            row.addWidget(b)
        lay.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(QtWidgets.QLabel("Speed:"))
        self.speed = QtWidgets.QComboBox()
        for s in SPEEDS:
            self.speed.addItem(f"{s:g}x", s)
        self.speed.setCurrentIndex(SPEEDS.index(1.0))
        row.addWidget(self.speed, 1)
        self.loop = QtWidgets.QCheckBox("Loop")
        self.loop.setToolTip("play the whole log over and over")
        row.addWidget(self.loop)
        lay.addLayout(row)
        self.events = QtWidgets.QListWidget()
        self.events.setWordWrap(True)
        self.events.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        lay.addWidget(QtWidgets.QLabel("Markers and alerts (double-click to jump):"))
        lay.addWidget(self.events, 1)
        keys = QtWidgets.QLabel("Space play/pause, Left/Right step a frame, Shift+Left/Right \u00b11 s")
        keys.setWordWrap(True)
        lay.addWidget(keys)
        self.open.clicked.connect(lambda: act(self._open_log_dialog))
        self.library.search_changed.connect(lambda text: act(lambda: self._show_library(text)))
        self.library.open_requested.connect(lambda e: act(lambda: logic.open_library_log(e)))
        self.play.clicked.connect(lambda on: act(lambda: self._play(on)))
        self.step_back.clicked.connect(lambda: act(lambda: self._step(-1)))
        self.step_fwd.clicked.connect(lambda: act(lambda: self._step(1)))
        self.speed.currentIndexChanged.connect(lambda _i: act(lambda: logic.set_speed(self.speed.currentData())))
        self.loop.toggled.connect(lambda on: act(lambda: logic.set_loop(on)))
        self.timeline.seek.connect(lambda t_s: act(lambda: self._seek(t_s)))
        self.events.itemDoubleClicked.connect(
            lambda it: act(lambda: self._seek(it.data(QtCore.Qt.ItemDataRole.UserRole))))

    def _show_library(self, text: str) -> None:
        self.library.show_logs(self.logic.library_logs(text))

    def shown(self) -> None:
        """Read the library again: logs recorded meanwhile (here or by palpate record) show up."""
        self.act(lambda: self._show_library(self.library.search.text()))

    def _open_log_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open a Palpate log", "",
                                                        "Palpate logs (*.mcap);;All files (*)")
        if path:
            self.logic.open_log(path)

    def _play(self, on: bool) -> None:
        try:
            self.logic.play(on)
        finally:
            self._show_playing()

    def _step(self, frames: int) -> None:
        self.logic.step(frames)
        self._show_playing()

    def _seek(self, t_s: float) -> None:
        self.logic.seek(t_s)
        self.timeline.set_position(self.logic.replay.position_s)

    def _show_playing(self) -> None:
        rp = self.logic.replay
        playing = rp is not None and rp.playing
        self.play.setChecked(playing)
        self.play.setText("Pause" if playing else "\u25b6 Play")

    def show_speed(self, speed: float) -> None:
        """Select the list's speed nearest to ``speed``."""
        i = min(range(len(SPEEDS)), key=lambda k: abs(math.log(SPEEDS[k]) - math.log(speed)))
        blocker = QtCore.QSignalBlocker(self.speed)
        self.speed.setCurrentIndex(i)
        del blocker

    def show_context(self, opened: Opened | None) -> None:
        """The log that is open, or what streams instead."""
        rp = opened.replay if opened is not None else None
        self.events.clear()
        self._show_playing()
        if rp is None:
            self.path.setText("no log open" if opened is None
                              else f"not a log: {opened.label} streams live; open a log to review")
            self.timeline.set_log(0.0, [], [])
            return
        self.path.setText(opened.label)
        self.timeline.set_log(rp.duration_s, rp.markers, rp.alerts)
        for t, text in sorted(list(rp.markers) + [(t, "alert: " + a) for t, a in rp.alerts]):
            it = QtWidgets.QListWidgetItem(f"{t:8.2f} s  {text}")
            it.setData(QtCore.Qt.ItemDataRole.UserRole, float(t))
            self.events.addItem(it)
        self.show_speed(rp.speed)
        blocker = QtCore.QSignalBlocker(self.loop)
        self.loop.setChecked(rp.looping)
        del blocker

    def refresh(self) -> None:
        rp = self.logic.replay
        if rp is not None:
            self.timeline.set_position(rp.position_s)
            if self.play.isChecked() != rp.playing:
                self._show_playing()

    def key_space(self) -> None:
        self._play(not self.logic.need_replay().playing)

    def key_step(self, direction: int, big: bool) -> None:
        if big:
            self.logic.jump(direction)
        else:
            self._step(direction)
