"""The training panel's drawing: the tissue patch, the grasp position, marks and, after reveal, the truth.

It emits what the user did (``moved``, ``marked``, in mm); the training panel
routes it to its Logic.
"""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from app.panels import BLUE, ORANGE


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

