"""Who is training: the name (asked once, inline, never in a modal dialog that stops the session),
and a small plot of their history: hit rate per scored session, false marks under it."""

from __future__ import annotations

import html
import math

from PySide6 import QtCore, QtGui, QtWidgets

from app.library.link import ProgressPoint
from app.modes.panel import button

HIT = QtGui.QColor(42, 111, 151)
FALSE = QtGui.QColor(214, 120, 40)
SHOWN_SESSIONS = 20  # the newest; older ones are counted in the caption


class TraineeHistoryPlot(QtWidgets.QWidget):
    """Hit rate (0-100 %, line and dots) of the newest sessions, oldest left; false marks as bars."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.trainee = ""
        self.points: list[ProgressPoint] = []
        self.setMinimumHeight(96)
        self.setToolTip("your scored sessions: hit rate (line) and false marks (bars)")

    def set_history(self, trainee: str, points: list[ProgressPoint]) -> None:
        self.trainee, self.points = trainee, list(points)
        self.update()

    def caption(self) -> str:
        if not self.trainee:
            return "no trainee yet"
        n = len(self.points)
        if not n:
            return f"{self.trainee}: no scored sessions yet"
        last = self.points[-1]
        err = "" if math.isnan(last.localisation_error_mm) else f", {last.localisation_error_mm:.1f} mm"
        return (f"{self.trainee}: {n} session{'s' if n != 1 else ''}; last {last.hit_rate:.0%} hit, "
                f"{last.false_marks} false{err}")

    def paintEvent(self, _event) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        w, h = self.width(), self.height()
        x0, x1, y0, y1 = 36, w - 24, 20, h - 16
        p.fillRect(self.rect(), self.palette().base())
        p.setPen(self.palette().mid().color())
        p.drawRect(QtCore.QRectF(x0, y0, x1 - x0, y1 - y0))
        small = p.font()
        small.setPointSizeF(max(7.0, small.pointSizeF() - 1))
        p.setFont(small)
        p.setPen(self.palette().text().color())
        p.drawText(QtCore.QRectF(4, 0, w - 8, 16), QtCore.Qt.AlignmentFlag.AlignLeft, self.caption())
        p.drawText(QtCore.QRectF(0, y0 - 6, x0 - 4, 14), QtCore.Qt.AlignmentFlag.AlignRight, "100%")
        p.drawText(QtCore.QRectF(0, y1 - 8, x0 - 4, 14), QtCore.Qt.AlignmentFlag.AlignRight, "0")
        shown = self.points[-SHOWN_SESSIONS:]
        if not shown:
            p.end()
            return
        n = len(shown)
        step = (x1 - x0) / max(n, 1)
        most_false = max(max(q.false_marks for q in shown), 1)
        bar_h = 0.35 * (y1 - y0)
        for k, q in enumerate(shown):  # false marks: bars from the bottom, scaled to the most
            if q.false_marks:
                hb = bar_h * q.false_marks / most_false
                p.fillRect(QtCore.QRectF(x0 + k * step + step * 0.3, y1 - hb, step * 0.4, hb), FALSE)
        pts = [QtCore.QPointF(x0 + (k + 0.5) * step, y1 - q.hit_rate * (y1 - y0))
               for k, q in enumerate(shown)]
        p.setPen(QtGui.QPen(HIT, 2))
        if len(pts) > 1:
            p.drawPolyline(QtGui.QPolygonF(pts))
        p.setBrush(HIT)
        for pt in pts:
            p.drawEllipse(pt, 3, 3)
        p.setPen(FALSE)
        p.drawText(QtCore.QRectF(x1 + 2, y1 - bar_h - 6, 22, 14), QtCore.Qt.AlignmentFlag.AlignLeft,
                   str(most_false))
        p.end()


class TraineeBox(QtWidgets.QGroupBox):
    """The trainee's name with a Change button, the inline question for it, and the history plot."""

    name_entered = QtCore.Signal(str)

    def __init__(self, parent=None) -> None:
        super().__init__("Trainee", parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.name = QtWidgets.QLabel("(not set)")
        self.change = button("Change\u2026", "who is training: their scores are kept under this name")
        row.addWidget(self.name, 1)
        row.addWidget(self.change)
        lay.addLayout(row)
        self.prompt = QtWidgets.QWidget()
        ask = QtWidgets.QHBoxLayout(self.prompt)
        ask.setContentsMargins(0, 0, 0, 0)
        self.question = QtWidgets.QLabel("<b>Your name?</b> Your scores are kept under it:")
        self.answer = QtWidgets.QLineEdit()
        self.answer.setPlaceholderText("name")
        self.ok = button("OK")
        ask.addWidget(self.question)
        ask.addWidget(self.answer, 1)
        ask.addWidget(self.ok)
        self.prompt.hide()
        lay.addWidget(self.prompt)
        self.plot = TraineeHistoryPlot()
        lay.addWidget(self.plot)
        self.change.clicked.connect(lambda: self.ask(self.name.property("trainee") or ""))
        self.ok.clicked.connect(self._entered)
        self.answer.returnPressed.connect(self._entered)

    def ask(self, current: str = "") -> None:
        self.answer.setText(current)
        self.prompt.show()
        self.answer.setFocus()
        self.answer.selectAll()

    def _entered(self) -> None:
        if self.answer.text().strip():
            self.name_entered.emit(self.answer.text())

    def show_trainee(self, name: str | None, points: list[ProgressPoint]) -> None:
        self.name.setProperty("trainee", name or "")
        self.name.setText(f"<b>{html.escape(name)}</b>" if name else "(not set)")
        if name:
            self.prompt.hide()
        self.plot.set_history(name or "", points)
