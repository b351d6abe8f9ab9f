"""The review panel's time axis: a log's duration with its markers and alerts; click or drag to seek."""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from app.panels import BLUE, ORANGE, RED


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

