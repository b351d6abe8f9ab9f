"""Every setting the window offers takes effect at once on the running session (real backend)."""

from __future__ import annotations

import numpy as np
import pytest

from app.backend import Backend
from app.window import image_array


@pytest.fixture
def backend(tmp_path):
    return Backend(record_dir=tmp_path / "recordings", seed=5)


def active_kinds(w) -> set:
    return {a.kind for a in w.session.active_alerts}


def grasping(w) -> bool:
    s = w.session
    return s is not None and s.live and s.latest.grasp_force_n > 4.5


def test_overforce_threshold_changed_mid_session_reaches_alerts_and_cues(make_window, backend, qtbot):
    w = make_window(backend, source="sim:liver-with-tumour")
    qtbot.waitUntil(lambda: grasping(w), timeout=10000)  # the simulated grasp squeezes with about 6 N
    assert "overforce" not in active_kinds(w)
    pipeline = w.session.pipeline
    w.settings_form.widgets["overforce_threshold_n"].setValue(3.0)
    assert w.session.pipeline is pipeline, "the setting must reach the running pipeline, not a new one"
    assert w.gauge.threshold_n == 3.0
    qtbot.waitUntil(lambda: "overforce" in active_kinds(w), timeout=8000)
    qtbot.waitUntil(lambda: "overforce" in w.cues_heard, timeout=5000)
    w.settings_form.widgets["overforce_threshold_n"].setValue(60.0)
    qtbot.waitUntil(lambda: "overforce" not in active_kinds(w), timeout=8000)
    assert w.session.pipeline is pipeline


def test_colour_mode_volume_and_mute_take_effect_mid_session(make_window, backend, qtbot):
    w = make_window(backend, source="sim:liver-with-tumour", audio=True)
    qtbot.waitUntil(lambda: grasping(w), timeout=10000)
    w.view.set_camera("top")
    before = image_array(w.view.grab_image())
    w.settings_form.set_value("colour_mode", "modulus")
    assert w.view.colour_mode == "modulus"
    after = image_array(w.view.grab_image())
    assert np.abs(after.astype(int) - before.astype(int)).max(axis=-1).mean() > 5, "the jaw was not recoloured"
    # the output's own volume (what a sink, where there is one, is set to at once: AudioOutput.set_volume)
    w.settings_form.widgets["volume"].setValue(30)
    assert w.audio.volume == pytest.approx(0.3)
    w.settings_form.widgets["muted"].setChecked(True)
    assert w.audio.muted
    w.settings_form.widgets["muted"].setChecked(False)
    assert not w.audio.muted and w.audio.volume == pytest.approx(0.3)
