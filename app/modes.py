"""The three modes' side panels: Training, Monitor and Review, and their drawings.

``TissueMap`` draws the tissue patch with the grasp position, the trainee's marks
and, after reveal, the true inclusions. ``Timeline`` draws a log's duration
with its markers and alerts and seeks by click or drag. They emit what the user
did; the window routes it to the backend.
"""

from __future__ import annotations

import math

from PySide6 import QtCore, QtGui, QtWidgets

from app.panels import BLUE, ORANGE, RED

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 10.0)


class TissueMap(QtWidgets.QWidget):
    """Top view of the tissue patch (x right, y up, mm) with the jaw's footprint at the grasp position."""

    moved = QtCore.Signal(float, float)      # grasp centre, mm
    marked = QtCore.Signal(float, float)     # a suspected inclusion, mm

    def __init__(self, parent=None):
        super().__init__(parent)
        self.size_mm = (60.0, 30.0)
        self.footprint_mm = (40.0, 20.0)
        self.position_mm = (30.0, 15.0)
        self.marks: list[tuple[float, float]] = []
        self.truth: list[tuple[float, float, float]] = []  # (x, y, radius) after reveal
        self.setMinimumSize(240, 140)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.StrongFocus)
        self.setMouseTracking(False)

    def set_patch(self, size_mm, footprint_mm, position_mm) -> None:
        self.size_mm = (float(size_mm[0]), float(size_mm[1]))
        self.footprint_mm = (float(footprint_mm[0]), float(footprint_mm[1]))
        self.position_mm = (float(position_mm[0]), float(position_mm[1]))
        self.marks, self.truth = [], []
        self.update()

    def set_position(self, x_mm: float, y_mm: float) -> None:
        self.position_mm = (x_mm, y_mm)
        self.update()

    def _frame(self) -> tuple[float, float, float]:
        """(scale px/mm, x0 px, y0 px) so the patch fits with a margin."""
        w, h = self.width() - 20, self.height() - 30
        s = min(w / self.size_mm[0], h / self.size_mm[1])
        x0 = (self.width() - s * self.size_mm[0]) / 2
        y0 = 20 + (h - s * self.size_mm[1]) / 2
        return s, x0, y0

    def to_px(self, x_mm: float, y_mm: float) -> QtCore.QPointF:
        s, x0, y0 = self._frame()
        return QtCore.QPointF(x0 + x_mm * s, y0 + (self.size_mm[1] - y_mm) * s)

    def to_mm(self, pt: QtCore.QPointF) -> tuple[float, float]:
        s, x0, y0 = self._frame()
        x = (pt.x() - x0) / s
        y = self.size_mm[1] - (pt.y() - y0) / s
        return (min(max(x, 0.0), self.size_mm[0]), min(max(y, 0.0), self.size_mm[1]))

    def paintEvent(self, _event) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        s, x0, y0 = self._frame()
        patch = QtCore.QRectF(x0, y0, self.size_mm[0] * s, self.size_mm[1] * s)
        p.fillRect(self.rect(), self.palette().window())
        p.setBrush(QtGui.QColor(232, 170, 160))
        p.setPen(QtGui.QPen(QtGui.QColor(120, 60, 50), 1))
        p.drawRect(patch)
        for (x, y, r) in self.truth:
            p.setBrush(QtGui.QColor(120, 30, 30, 150))
            p.setPen(QtGui.QPen(QtGui.QColor(90, 0, 0), 1.5))
            p.drawEllipse(self.to_px(x, y), r * s, r * s)
        fx, fy = self.footprint_mm
        cx, cy = self.position_mm
        tl = self.to_px(cx - fx / 2, cy + fy / 2)
        p.setBrush(QtGui.QColor(0, 114, 178, 60))
        p.setPen(QtGui.QPen(BLUE, 2))
        p.drawRect(QtCore.QRectF(tl.x(), tl.y(), fx * s, fy * s))
        c = self.to_px(cx, cy)
        p.drawLine(c + QtCore.QPointF(-5, 0), c + QtCore.QPointF(5, 0))
        p.drawLine(c + QtCore.QPointF(0, -5), c + QtCore.QPointF(0, 5))
        p.setPen(QtGui.QPen(ORANGE.darker(130), 3))
        for (x, y) in self.marks:
            m = self.to_px(x, y)
            p.drawLine(m + QtCore.QPointF(-6, -6), m + QtCore.QPointF(6, 6))
            p.drawLine(m + QtCore.QPointF(-6, 6), m + QtCore.QPointF(6, -6))
        p.setPen(self.palette().text().color())
        p.drawText(QtCore.QRectF(0, 0, self.width(), 18), QtCore.Qt.AlignmentFlag.AlignHCenter,
                   f"grasp at ({cx:.1f}, {cy:.1f}) mm  -  patch {self.size_mm[0]:g} x {self.size_mm[1]:g} mm")
        p.end()

    def mousePressEvent(self, ev) -> None:
        self.setFocus()
        x, y = self.to_mm(ev.position())
        if ev.button() == QtCore.Qt.MouseButton.RightButton or (
                ev.modifiers() & QtCore.Qt.KeyboardModifier.ShiftModifier):
            self.marked.emit(x, y)
        else:
            self.moved.emit(x, y)

    def mouseMoveEvent(self, ev) -> None:
        if ev.buttons() & QtCore.Qt.MouseButton.LeftButton:
            self.moved.emit(*self.to_mm(ev.position()))

    def keyPressEvent(self, ev) -> None:
        step = 5.0 if ev.modifiers() & QtCore.Qt.KeyboardModifier.ShiftModifier else 1.0
        d = {QtCore.Qt.Key.Key_Left: (-step, 0), QtCore.Qt.Key.Key_Right: (step, 0),
             QtCore.Qt.Key.Key_Up: (0, step), QtCore.Qt.Key.Key_Down: (0, -step)}.get(ev.key())
        if d is not None:
            x = min(max(self.position_mm[0] + d[0], 0.0), self.size_mm[0])
            y = min(max(self.position_mm[1] + d[1], 0.0), self.size_mm[1])
            self.moved.emit(x, y)
        elif ev.key() in (QtCore.Qt.Key.Key_M, QtCore.Qt.Key.Key_Space):
            self.marked.emit(*self.position_mm)
        else:
            super().keyPressEvent(ev)


class Timeline(QtWidgets.QWidget):
    """A log's time axis with markers (triangles) and alerts (red ticks); click or drag to seek."""

    seek = QtCore.Signal(float)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.duration_s = 0.0
        self.position_s = 0.0
        self.markers: list[tuple[float, str]] = []
        self.alerts: list[tuple[float, str]] = []
        self.setMinimumHeight(56)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Fixed)

    def set_log(self, duration_s: float, markers, alerts) -> None:
        self.duration_s = max(float(duration_s), 0.0)
        self.markers, self.alerts = list(markers), list(alerts)
        self.update()

    def set_position(self, t_s: float) -> None:
        if t_s != self.position_s:
            self.position_s = t_s
            self.update()

    def _x(self, t: float) -> float:
        return 8 + (self.width() - 16) * (t / self.duration_s if self.duration_s > 0 else 0.0)

    def time_at(self, x_px: float) -> float:
        if self.duration_s <= 0:
            return 0.0
        return min(max((x_px - 8) / (self.width() - 16), 0.0), 1.0) * self.duration_s

    def paintEvent(self, _event) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        w, h = self.width(), self.height()
        p.fillRect(self.rect(), self.palette().base())
        p.setPen(self.palette().mid().color())
        p.drawLine(QtCore.QPointF(8, h / 2), QtCore.QPointF(w - 8, h / 2))
        p.setPen(QtGui.QPen(RED, 2))
        for t, _ in self.alerts:
            x = self._x(t)
            p.drawLine(QtCore.QPointF(x, h / 2 - 8), QtCore.QPointF(x, h / 2 + 8))
        p.setBrush(ORANGE)
        p.setPen(QtGui.QPen(ORANGE.darker(150), 1))
        for t, _ in self.markers:
            x = self._x(t)
            p.drawPolygon(QtGui.QPolygonF([QtCore.QPointF(x, h / 2 - 4), QtCore.QPointF(x - 6, 6),
                                           QtCore.QPointF(x + 6, 6)]))
        x = self._x(self.position_s)
        p.setPen(QtGui.QPen(BLUE, 3))
        p.drawLine(QtCore.QPointF(x, 2), QtCore.QPointF(x, h - 2))
        p.setPen(self.palette().text().color())
        p.drawText(QtCore.QRectF(8, h - 16, w - 16, 16), QtCore.Qt.AlignmentFlag.AlignLeft,
                   f"{self.position_s:7.2f} s")
        p.drawText(QtCore.QRectF(8, h - 16, w - 16, 16), QtCore.Qt.AlignmentFlag.AlignRight,
                   f"{self.duration_s:.2f} s")
        p.end()

    def mousePressEvent(self, ev) -> None:
        if self.duration_s > 0:
            self.seek.emit(self.time_at(ev.position().x()))

    def mouseMoveEvent(self, ev) -> None:
        if ev.buttons() & QtCore.Qt.MouseButton.LeftButton and self.duration_s > 0:
            self.seek.emit(self.time_at(ev.position().x()))


def _button(text: str, tip: str = "") -> QtWidgets.QPushButton:
    b = QtWidgets.QPushButton(text)
    if tip:
        b.setToolTip(tip)
    return b


class TrainingPanel(QtWidgets.QWidget):
    """Scenario picker, the tissue drawing, mark / reveal, and the score."""

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.scenario = QtWidgets.QComboBox()
        self.start = _button("Start", "start the chosen scenario (new hidden inclusions)")
        row.addWidget(QtWidgets.QLabel("Scenario:"))
        row.addWidget(self.scenario, 1)
        row.addWidget(self.start)
        lay.addLayout(row)
        self.description = QtWidgets.QLabel("")
        self.description.setWordWrap(True)
        lay.addWidget(self.description)
        self.tissue = TissueMap()
        lay.addWidget(self.tissue, 1)
        hint = QtWidgets.QLabel("Arrows move the grasper (shift: 5 mm), click or drag to move; "
                                "right-click or M marks a suspected inclusion.")
        hint.setWordWrap(True)
        lay.addWidget(hint)
        row = QtWidgets.QHBoxLayout()
        self.mark = _button("Mark here", "mark a suspected inclusion at the grasp centre")
        self.clear = _button("Clear marks")
        self.reveal = _button("Reveal && score")
        for b in (self.mark, self.clear, self.reveal):
            row.addWidget(b)
        lay.addLayout(row)
        self.score = QtWidgets.QLabel("Find the hidden inclusions, mark them, then reveal.")
        self.score.setWordWrap(True)
        self.score.setTextFormat(QtCore.Qt.TextFormat.RichText)
        lay.addWidget(self.score)


class MonitorPanel(QtWidgets.QWidget):
    """Serial port or emulator path, connect/disconnect, record with markers."""

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addWidget(QtWidgets.QLabel("Serial port or emulator path:"))
        row = QtWidgets.QHBoxLayout()
        self.port = QtWidgets.QComboBox()
        self.port.setEditable(True)
        self.port.setMinimumContentsLength(18)
        self.refresh = _button("\u21bb", "rescan serial ports")
        self.refresh.setMaximumWidth(32)
        row.addWidget(self.port, 1)
        row.addWidget(self.refresh)
        lay.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        self.connect_btn = _button("Connect")
        self.disconnect_btn = _button("Disconnect")
        row.addWidget(self.connect_btn)
        row.addWidget(self.disconnect_btn)
        lay.addLayout(row)
        box = QtWidgets.QGroupBox("Recording")
        bl = QtWidgets.QVBoxLayout(box)
        row = QtWidgets.QHBoxLayout()
        self.record = _button("\u25cf Record")
        self.record.setCheckable(True)
        row.addWidget(self.record)
        self.rec_label = QtWidgets.QLabel("not recording")
        self.rec_label.setWordWrap(True)
        row.addWidget(self.rec_label, 1)
        bl.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        self.marker_text = QtWidgets.QLineEdit()
        self.marker_text.setPlaceholderText("marker text")
        self.marker = _button("Add marker")
        row.addWidget(self.marker_text, 1)
        row.addWidget(self.marker)
        bl.addLayout(row)
        lay.addWidget(box)
        self.info = QtWidgets.QLabel("")
        self.info.setWordWrap(True)
        lay.addWidget(self.info)
        lay.addStretch(1)


class ReviewPanel(QtWidgets.QWidget):
    """Open a log; play/pause, speed, step, timeline."""

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.open = _button("Open log\u2026")
        self.path = QtWidgets.QLabel("no log open")
        self.path.setWordWrap(True)
        row.addWidget(self.open)
        row.addWidget(self.path, 1)
        lay.addLayout(row)
        self.timeline = Timeline()
        lay.addWidget(self.timeline)
        row = QtWidgets.QHBoxLayout()
        self.step_back = _button("\u25c0 Step", "step back one frame (Left; Shift+Left: 1 s)")
        self.play = _button("\u25b6 Play", "play / pause (Space)")
        self.play.setCheckable(True)
        self.step_fwd = _button("Step \u25b6", "step forward one frame (Right; Shift+Right: 1 s)")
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

    def set_speed(self, speed: float) -> None:
        i = min(range(len(SPEEDS)), key=lambda k: abs(math.log(SPEEDS[k]) - math.log(speed)))
        self.speed.setCurrentIndex(i)
