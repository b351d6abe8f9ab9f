"""The alert's place on the jaw: the real window outlines a pulsing vessel in magenta, a stiff spot in white."""

from __future__ import annotations

import numpy as np

from app.backend import Backend
from app.jaw_alerts import OUTLINED_KINDS, outline_segments
from app.window import image_array

MAGENTA = np.array(OUTLINED_KINDS["vessel"][0]) * 255


def magenta_pixels(w) -> int:
    img = image_array(w.view.grab_image()).astype(int)
    return int((np.abs(img - MAGENTA).max(axis=2) < 40).sum())


def active(w, kind):
    m = w.session.latest
    return next((a for a in m.alerts if a.kind == kind), None) if m is not None and w.session.live else None


def test_outline_of_a_taxel_set_is_its_boundary():
    assert len(outline_segments([(0, 0)], 4, 4)) == 4
    assert len(outline_segments([(0, 0), (0, 1)], 4, 4)) == 6  # the shared edge is no outline
    assert len(outline_segments([(r, c) for r in range(3) for c in range(3)], 4, 4)) == 12
    assert len(outline_segments([(9, 9)], 4, 4)) == 0  # off the array: nothing


def test_the_window_outlines_the_vessel_while_it_pulses_and_nothing_on_healthy_tissue(make_window, tmp_path,
                                                                                       qtbot):
    w = make_window(Backend(record_dir=tmp_path), source="sim:liver-with-tumour")
    w.view.set_camera("top")
    qtbot.wait(3000)  # healthy liver at the middle: a grasp, no alert
    assert not any(w.view.alert_outlines.shown(k) for k in OUTLINED_KINDS)
    assert magenta_pixels(w) == 0
    w.open_source("sim:artery-under-fat")
    qtbot.waitUntil(lambda: active(w, "vessel") is not None, timeout=20000)
    vessel = active(w, "vessel")
    assert w.view.alert_outlines.shown("vessel") == tuple(vessel.taxels)
    assert magenta_pixels(w) > 100, "no magenta outline on the jaw while the vessel alert is raised"
    assert "pulsing vessel (magenta outline)" in w.view.alert_outlines.caption.GetInput()
