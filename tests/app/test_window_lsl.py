"""The window's "Publish on LSL" setting: off by default, says so when on, read by a plain inlet."""

from __future__ import annotations

import numpy as np
import pylsl

from app.backend import Backend


def _map_inlet(label: str, timeout: float = 15.0):
    pred = f"name='palpate-map' and contains(source_id, '{label}')"
    found = pylsl.resolve_bypred(pred, 1, timeout)
    return pylsl.StreamInlet(found[0]) if found else None


def test_publish_on_lsl_in_the_real_window(make_window, qtbot, tmp_path):
    w = make_window(Backend(record_dir=tmp_path, seed=3), source="sim:liver-with-tumour")
    label = w.session.label
    assert w.parameters["publish_lsl"] is False  # off by default
    assert w.session.publisher is None
    assert "LSL" not in w.status.text()
    w.settings_form.widgets["publish_lsl"].click()  # what a person does
    assert w.parameters["publish_lsl"] is True
    qtbot.waitUntil(lambda: "publishing on LSL" in w.status.text(), timeout=3000)
    assert "no authentication" in w.status.text()
    inlet = _map_inlet(label)
    assert inlet is not None, "the window publishes no palpate-map"
    info = inlet.info(timeout=5.0)
    assert info.channel_count() == 16 * 8
    inlet.open_stream(timeout=5.0)
    samples = []
    qtbot.waitUntil(lambda: samples.extend(inlet.pull_chunk(timeout=0.0)[0]) or len(samples) >= 10,
                    timeout=15000)
    assert np.array(samples).shape[1] == 16 * 8
    out = tmp_path / "window.png"
    w.grab_composite().save(str(out))
    w.settings_form.widgets["publish_lsl"].click()
    assert w.session.publisher is None
    qtbot.waitUntil(lambda: "publishing on LSL" not in w.status.text(), timeout=3000)
