"""The time plot's curves: one segment between each two consecutive samples with data, drawn as
a list of QLineF would draw them."""

from __future__ import annotations

import numpy as np
from PySide6 import QtCore

from app.panels import TimePlot
from app.window import image_array


def _series():
    t = np.linspace(0.0, 10.0, 401)
    force = 5 + 3 * np.sin(t * 3)
    force[100:110] = np.nan  # no data for a while: a gap, no segment across it
    ratio = 0.5 + 0.3 * np.cos(t * 2)
    ratio[-1] = np.nan
    return t, force, ratio


def test_point_pairs_join_consecutive_samples_and_skip_gaps(qtbot):
    plot = TimePlot()
    qtbot.addWidget(plot)
    t, force, _ = _series()
    pairs = plot._point_pairs(t, force, 0.0, 100.0, 0.0, 50.0, 0.0, 10.0, t[-1])
    pts = np.array([(pairs.at(i).x(), pairs.at(i).y()) for i in range(pairs.size())]).reshape(-1, 2, 2)
    joined = np.flatnonzero(np.isfinite(force[:-1]) & np.isfinite(force[1:]))
    assert len(pts) == len(joined) == 400 - 11
    xs = (t - (t[-1] - 10.0)) / 10.0 * 100.0
    ys = 50.0 - force / 10.0 * 50.0
    assert np.allclose(pts[:, 0], np.stack([xs[joined], ys[joined]], 1))
    assert np.allclose(pts[:, 1], np.stack([xs[joined + 1], ys[joined + 1]], 1))
    assert plot._point_pairs(t[:1], force[:1], 0.0, 100.0, 0.0, 50.0, 0.0, 10.0, t[0]).size() == 0
    assert plot._point_pairs(t, np.full_like(t, np.nan), 0.0, 100.0, 0.0, 50.0, 0.0, 10.0, t[-1]).size() == 0


def test_plot_draws_as_a_list_of_lines_would(qtbot, monkeypatch):
    plot = TimePlot()
    qtbot.addWidget(plot)
    plot.resize(640, 160)
    plot.set_series(*_series(), threshold_n=7.0)
    drawn = image_array(plot.grab().toImage())

    def as_lines(p, pairs):
        p.drawLines([QtCore.QLineF(pairs.at(i), pairs.at(i + 1)) for i in range(0, pairs.size(), 2)])
    monkeypatch.setattr(TimePlot, "_draw_pairs", staticmethod(as_lines))
    reference = image_array(plot.grab().toImage())
    assert drawn.std() > 5
    assert np.array_equal(drawn, reference)
