"""The window's side panels: grasp-force gauge, selected taxel, time plot, alerts, status.

Each panel binds to values the session already holds and draws them; none of
them computes a physical quantity.
"""

from __future__ import annotations

import math

import numpy as np
import shiboken6
from PySide6 import QtCore, QtGui, QtWidgets

from devices.types import FILM_NAMES, SourceState, SourceStats
from feedback.types import FORCE_ONLY_TEXT, Alert, Flag, TactileMap

RED = QtGui.QColor(213, 94, 0)      # Okabe-Ito vermillion
BLUE = QtGui.QColor(0, 114, 178)    # Okabe-Ito blue
ORANGE = QtGui.QColor(230, 159, 0)  # Okabe-Ito orange


class ForceGauge(QtWidgets.QWidget):
    """Horizontal bar of the grasp force, 0..full scale, with the overforce threshold marked."""

    def __init__(self, threshold_n: float, parent=None, full_scale_n: float = 30.0):
        super().__init__(parent)
        self.threshold_n = threshold_n
        self.full_scale_n = full_scale_n
        self.force_n = float("nan")
        self.setMinimumHeight(54)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Fixed)

    def set_threshold(self, threshold_n: float) -> None:
        if not (math.isfinite(threshold_n) and threshold_n > 0):
            raise ValueError(f"overforce threshold must be a positive number of newtons, got {threshold_n!r}")
        self.threshold_n = float(threshold_n)
        self.full_scale_n = max(self.full_scale_n, 2 * self.threshold_n)
        self.update()

    def set_force(self, force_n: float) -> None:
        if force_n != self.force_n:
            self.force_n = force_n
            self.update()

    @property
    def over(self) -> bool:
        return math.isfinite(self.force_n) and self.force_n > self.threshold_n

    def paintEvent(self, _event) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        w, h = self.width(), self.height()
        bar = QtCore.QRectF(6, 20, w - 12, h - 36)
        p.setPen(QtGui.QPen(self.palette().mid().color()))
        p.setBrush(self.palette().base())
        p.drawRoundedRect(bar, 3, 3)
        f = self.force_n
        text = "grasp force: no data" if not math.isfinite(f) else f"grasp force {f:5.1f} N"
        if math.isfinite(f):
            frac = min(max(f / self.full_scale_n, 0.0), 1.0)
            fill = QtCore.QRectF(bar.left(), bar.top(), bar.width() * frac, bar.height())
            p.setBrush(RED if self.over else BLUE)
            p.setPen(QtCore.Qt.PenStyle.NoPen)
            p.drawRoundedRect(fill, 3, 3)
        x = bar.left() + bar.width() * min(self.threshold_n / self.full_scale_n, 1.0)
        p.setPen(QtGui.QPen(RED, 3))
        p.drawLine(QtCore.QPointF(x, bar.top() - 4), QtCore.QPointF(x, bar.bottom() + 4))
        p.setPen(self.palette().text().color())
        font = p.font()
        font.setBold(self.over)
        p.setFont(font)
        p.drawText(QtCore.QRectF(6, 0, w - 12, 18), QtCore.Qt.AlignmentFlag.AlignLeft, text + ("  OVERFORCE" if self.over else ""))
        font.setBold(False)
        p.setFont(font)
        p.drawText(QtCore.QRectF(x - 60, h - 16, 120, 16), QtCore.Qt.AlignmentFlag.AlignHCenter,
                   f"limit {self.threshold_n:g} N")
        p.drawText(QtCore.QRectF(6, h - 16, 60, 16), QtCore.Qt.AlignmentFlag.AlignLeft, "0")
        p.drawText(QtCore.QRectF(w - 66, h - 16, 60, 16), QtCore.Qt.AlignmentFlag.AlignRight, f"{self.full_scale_n:g} N")
        p.end()


def _fmt(value: float, fmt: str, unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{fmt}}{(' ' + unit) if unit else ''}"


def thickness_text(tmap: TactileMap | None) -> tuple[str, str]:
    """The thickness the readings are inverted with (measured or assumed), and the jaw gap now."""
    t = None if tmap is None else tmap.thickness
    if t is None:
        return "-", "-"
    gap = "none reported" if math.isnan(t.gap_mm) else f"{t.gap_mm:.2f} mm"
    return t.describe().removeprefix("thickness "), gap


def contact_text(tmap: TactileMap | None) -> str:
    """The grasp's contact in a line: area, centre of pressure, the largest taxel force (the map's own numbers)."""
    if tmap is None or not tmap.live:
        return "contact: no data"
    peak, where = tmap.peak
    area = tmap.contact_area_mm2
    if area <= 0:
        return "contact: none"
    along, across = tmap.centre_of_pressure_mm
    return (f"contact {area:.0f} mm\u00b2, centre of pressure {along:.1f} / {across:.1f} mm "
            f"(along / across); peak {peak:.2f} N at row {where[0]}, col {where[1]}")


def contrast_text(tmap: TactileMap, r: int, c: int) -> str:
    """A taxel's pressure contrast with its standard error: "1.45x uniform tissue's (+-3 %), below"."""
    pc = tmap.pressure_contrast
    if pc is None or not math.isfinite(float(pc[r, c])):
        return "no reference (too little contact)"
    se = float(tmap.pressure_contrast_se[r, c])
    return f"{float(pc[r, c]):.2f}x uniform (\u00b1{100 * se:.0f} %), below"


def drift_offset_text(tmap: TactileMap, r: int, c: int) -> str:
    """The drift offsets subtracted from a taxel's films: "total -124 counts (compensated)", or "none"."""
    comp = tmap.drift_offset_counts
    if comp is None or not comp[:, r, c].any():
        return "none"
    names = FILM_NAMES[comp.shape[0]]
    parts = [f"{names[f]} {float(comp[f, r, c]):+.0f}" for f in range(comp.shape[0]) if comp[f, r, c] != 0]
    return ", ".join(parts) + " counts (compensated)"


class TaxelPanel(QtWidgets.QGroupBox):
    """The selected taxel: modulus with its interval, class, ratio, forces, quality; the readings'
    thickness (measured from the jaw gap, or assumed) and the jaw gap now."""

    FIELDS = ("taxel", "modulus", "pressure", "class", "force ratio", "rigid force", "total force",
              "quality (R\u00b2)", "contact", "drift offset", "thickness", "jaw gap")
    # what each reading senses (the rows' tooltips): the two channels answer two questions
    SENSES = {"modulus": "the surface: the force ratio senses the top fraction of a millimetre",
              "pressure": "what lies below: the total force over what uniform tissue would give "
                                   "there (1.00x: as uniform tissue; above: something stiffer under it)",
              "drift offset": "the offset the drift compensation subtracts from each film's counts, learnt "
                              "with the jaw open (none: no drift established)"}

    def __init__(self, parent=None, class_names: list[str] | None = None):
        super().__init__("Selected taxel (click the jaw)", parent)
        self.class_names = list(class_names or [])
        form = QtWidgets.QFormLayout(self)
        form.setContentsMargins(8, 4, 8, 4)
        form.setVerticalSpacing(2)
        self.labels: dict[str, QtWidgets.QLabel] = {}
        for name in self.FIELDS:
            lab = QtWidgets.QLabel("-")
            lab.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
            if name in self.SENSES:
                lab.setToolTip(self.SENSES[name])
            form.addRow(name + ":", lab)
            self.labels[name] = lab

    def show_taxel(self, tmap: TactileMap | None, taxel: tuple[int, int] | None) -> None:
        live = tmap is not None and tmap.live
        thickness, gap = thickness_text(tmap) if live else ("no data", "no data")
        if taxel is None:
            for lab in self.labels.values():
                lab.setText("-")
            self.labels["taxel"].setText("none selected")
            self.labels["thickness"].setText(thickness)
            self.labels["jaw gap"].setText(gap)
            return
        r, c = taxel
        self.labels["taxel"].setText(f"row {r}, col {c}")
        self.labels["thickness"].setText(thickness)
        self.labels["jaw gap"].setText(gap)
        if not live:
            for k, lab in self.labels.items():
                if k != "taxel":
                    lab.setText("no data")
            return
        if tmap.force_only:
            self._show_force_only(tmap, r, c)
            return
        flag = Flag(int(tmap.flag[r, c]))
        mod, lo, hi = (float(a[r, c]) for a in (tmap.modulus_kpa, tmap.modulus_lo_kpa, tmap.modulus_hi_kpa))
        age = float(tmap.held_age_s[r, c]) if tmap.held_age_s is not None else math.nan
        held = f"  held {age:.1f} s" if math.isfinite(age) else ""
        if flag is Flag.OK:
            self.labels["modulus"].setText(f"{mod:.3g} kPa  [{_fmt(lo, '.3g')} - {_fmt(hi, '.3g')}], surface{held}")
            ci = int(tmap.class_index[r, c])
            self.labels["class"].setText(self.class_names[ci] if 0 <= ci < len(self.class_names) else str(ci))
        else:
            self.labels["modulus"].setText(flag.text)
            self.labels["class"].setText(flag.text)
        ratio, se = float(tmap.force_ratio[r, c]), float(tmap.force_ratio_se[r, c])
        self.labels["force ratio"].setText(f"{_fmt(ratio, '.3f')} \u00b1 {_fmt(se, '.3f')}")
        self.labels["rigid force"].setText(_fmt(float(tmap.rigid_force_n[r, c]), ".3f", "N"))
        self.labels["total force"].setText(_fmt(float(tmap.total_force_n[r, c]), ".3f", "N"))
        self.labels["quality (R\u00b2)"].setText(
            f"{_fmt(float(tmap.quality_r2[r, c]), '.2f')}, amplitude {_fmt(float(tmap.amplitude_n[r, c]), '.3f', 'N')}")
        self.labels["contact"].setText("yes" if bool(tmap.contact[r, c]) else "no")
        self.labels["pressure"].setText(contrast_text(tmap, r, c))
        self.labels["drift offset"].setText(drift_offset_text(tmap, r, c))

    def _show_force_only(self, tmap: TactileMap, r: int, c: int) -> None:
        """A force-only sensor's taxel: its force and pressure; where a modulus would be, that it has none."""
        for key in ("modulus", "class", "force ratio", "rigid force", "quality (R\u00b2)"):
            self.labels[key].setText("force only: no stiffness" if key == "modulus" else "-")
        force = float(tmap.total_force_n[r, c])
        self.labels["total force"].setText(
            f"{_fmt(force, '.3f', 'N')}, {_fmt(float(tmap.pressure_kpa[r, c]), '.3g', 'kPa')}")
        self.labels["contact"].setText("yes" if bool(tmap.contact[r, c]) else "no")
        self.labels["pressure"].setText(contrast_text(tmap, r, c))
        self.labels["drift offset"].setText(drift_offset_text(tmap, r, c))
        self.setToolTip(FORCE_ONLY_TEXT)


class TimePlot(QtWidgets.QWidget):
    """Total grasp force (left axis, N) and the selected taxel's force ratio (right axis) over time."""

    def __init__(self, parent=None, window_s: float = 10.0):
        super().__init__(parent)
        self.window_s = window_s
        self._t = np.empty(0)
        self._force = np.empty(0)
        self._ratio = np.empty(0)
        self.threshold_n = float("nan")
        self.force_only = False  # a force-only sensor: no force ratio to plot, and the plot says so
        self.setMinimumHeight(140)

    def set_series(self, t: np.ndarray, force_n: np.ndarray, ratio: np.ndarray, threshold_n: float) -> None:
        self._t, self._force, self._ratio, self.threshold_n = t, force_n, ratio, threshold_n
        self.update()

    def _point_pairs(self, t, y, x0, x1, y0, y1, lo, hi, t_end) -> QtGui.QPolygonF:
        """The curve as (start, end) point pairs between consecutive samples, none across NaN (no
        data: a gap), written by numpy straight into the polygon's memory: no Python object per
        segment (a QLineF each cost more than drawing them)."""
        pairs = QtGui.QPolygonF()
        if t.size < 2:
            return pairs
        xs = x0 + (t - (t_end - self.window_s)) / self.window_s * (x1 - x0)
        ys = y1 - (np.clip(y, lo, hi) - lo) / (hi - lo) * (y1 - y0)
        keep = np.isfinite(ys[:-1]) & np.isfinite(ys[1:])
        ends = np.stack([xs[:-1], ys[:-1], xs[1:], ys[1:]], axis=1)[keep]
        if len(ends):
            pairs.resize(2 * len(ends))
            # QPolygonF is a contiguous array of QPointF (two qreal = float64): pyqtgraph's way in
            np.frombuffer(shiboken6.VoidPtr(pairs.data(), ends.nbytes, True), np.float64)[:] = ends.ravel()
        return pairs

    @staticmethod
    def _draw_pairs(p: QtGui.QPainter, pairs: QtGui.QPolygonF) -> None:
        if pairs.size():
            p.drawLines(pairs.data(), pairs.size() // 2)  # QPainter::drawLines(const QPointF *pairs, int n)

    def paintEvent(self, _event) -> None:
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing, False)  # 10x cheaper on a raster paint engine
        w, h = self.width(), self.height()
        x0, x1, y0, y1 = 44, w - 40, 18, h - 22
        p.fillRect(self.rect(), self.palette().base())
        p.setPen(self.palette().mid().color())
        p.drawRect(QtCore.QRectF(x0, y0, x1 - x0, y1 - y0))
        t, f, r = self._t, self._force, self._ratio
        t_end = float(t[-1]) if t.size else 0.0
        fmax = np.nanmax(f) if f.size and np.isfinite(f).any() else 0.0
        thr = self.threshold_n if math.isfinite(self.threshold_n) else 0.0
        f_hi = max(1.0, 1.2 * max(fmax, thr))
        if math.isfinite(self.threshold_n):
            yt = y1 - self.threshold_n / f_hi * (y1 - y0)
            p.setPen(QtGui.QPen(RED, 1, QtCore.Qt.PenStyle.DashLine))
            p.drawLine(QtCore.QPointF(x0, yt), QtCore.QPointF(x1, yt))
        # 2 px lines as separate segments: a raster engine strokes a joined 2 px polyline 7x slower
        p.setPen(QtGui.QPen(BLUE, 2))
        self._draw_pairs(p, self._point_pairs(t, f, x0, x1, y0, y1, 0.0, f_hi, t_end))
        p.setPen(QtGui.QPen(ORANGE, 2))
        self._draw_pairs(p, self._point_pairs(t, r, x0, x1, y0, y1, 0.0, 1.0, t_end))
        p.setPen(self.palette().text().color())
        small = p.font()
        small.setPointSizeF(max(7.0, small.pointSizeF() - 1))
        p.setFont(small)
        p.drawText(QtCore.QRectF(0, y0 - 4, x0 - 4, 14), QtCore.Qt.AlignmentFlag.AlignRight, f"{f_hi:.0f}")
        p.drawText(QtCore.QRectF(0, y1 - 10, x0 - 4, 14), QtCore.Qt.AlignmentFlag.AlignRight, "0")
        p.drawText(QtCore.QRectF(x1 + 4, y0 - 4, 36, 14), QtCore.Qt.AlignmentFlag.AlignLeft, "1.0")
        p.drawText(QtCore.QRectF(x1 + 4, y1 - 10, 36, 14), QtCore.Qt.AlignmentFlag.AlignLeft, "0")
        p.drawText(QtCore.QRectF(x0, y1 + 4, x1 - x0, 16), QtCore.Qt.AlignmentFlag.AlignHCenter,
                   f"last {self.window_s:g} s")
        p.setPen(BLUE)
        p.drawText(QtCore.QRectF(x0 + 4, 0, 200, 16), QtCore.Qt.AlignmentFlag.AlignLeft, "grasp force (N)")
        p.setPen(ORANGE)
        ratio_label = ("force only: no force ratio" if self.force_only else
                       "selected taxel force ratio" if np.isfinite(r).any() else "force ratio (select a taxel)")
        p.drawText(QtCore.QRectF(x1 - 240, 0, 240, 16), QtCore.Qt.AlignmentFlag.AlignRight, ratio_label)
        p.end()


class AlertsPanel(QtWidgets.QGroupBox):
    """Active alerts on top, then the log of raised and cleared alerts, newest first."""

    def __init__(self, parent=None):
        super().__init__("Alerts", parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        self.active = QtWidgets.QLabel("none")
        self.active.setWordWrap(True)
        self.list = QtWidgets.QListWidget()
        self.list.setMaximumHeight(110)
        self.list.setWordWrap(True)
        self.list.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        lay.addWidget(self.active)
        lay.addWidget(self.list)
        self._shown = 0
        self._active_text = ""

    def show_alerts(self, active: list[Alert], log) -> None:
        text = ("<b style='color:#d55e00'>" + "<br>".join(a.message for a in active) + "</b>" if active
                else "none active")
        if text != self._active_text:  # a label laid out again only when it says something new
            self._active_text = text
            self.active.setText(text)
        if len(log) != self._shown or (log and self.list.count() == 0):
            self.list.clear()
            for alert in reversed(log):
                self.list.addItem(f"{alert.t_s:.2f} s {alert.state.value}: {alert.message}")
            self._shown = len(log)


class StatusLine(QtWidgets.QLabel):
    """Source state, frame rate, latency, dropped and corrupt counts, masked taxels; red when not streaming."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setTextFormat(QtCore.Qt.TextFormat.PlainText)
        self.alarm = False

    def show_status(self, label: str, state: SourceState, stats: SourceStats, source_fps: float,
                    render_fps: float, latency_ms: float, audio: str, publishing: str = "",
                    alarm: str | None = None, masked: int = 0) -> None:
        """``publishing``: what the session publishes, as ``WindowLogic.publishing_text`` says it;
        ``alarm``: one line why nothing arrives (a source that never delivered), shown in red;
        ``masked``: how many taxels the health checks masked."""
        lat = "-" if not math.isfinite(latency_ms) else f"{latency_ms:.0f} ms"
        if publishing:
            audio += f"  |  {publishing}"
        what = f"{state.value}: {alarm}" if alarm else state.value
        zeros = f"  ZERO frames {stats.zero_frames}" if stats.zero_frames else ""  # a silent sensor is an alarm
        if masked:  # taxels the health checks masked: they read nothing (feedback/health.py)
            zeros += f"  |  {masked} taxel{'s' if masked != 1 else ''} masked (sensor fault)"
        text = (f"{label}  |  {what}  |  {source_fps:.0f} frames/s  |  view {render_fps:.0f} fps  |  "
                f"latency {lat}  |  dropped {stats.dropped}  corrupt {stats.corrupt}  "
                f"reconnects {stats.reconnects}  skipped {stats.skipped_before_hello + stats.unread_at_reconnect}"
                f"{zeros}  |  {audio}")
        if text != self.text():
            self.setText(text)
        alarm = bool(alarm) or state in (SourceState.STALLED, SourceState.DISCONNECTED)
        if alarm != self.alarm:
            self.alarm = alarm
            self.setStyleSheet("QLabel { background: #c0392b; color: white; font-weight: bold; padding: 2px; }"
                               if alarm else "")
