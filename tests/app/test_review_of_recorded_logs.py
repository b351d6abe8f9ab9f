"""Review in the real window on logs that ``palpate record`` and ``palpate simulate`` wrote:
their markers and alerts on the timeline and in the list, on the log's own clock."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.backend import Backend
from devices.log import open_recording

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, stdin=None):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=180,
                          cwd=ROOT, input=stdin)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def disc_phantom(tmp_path) -> Path:
    """A 40 kPa disc 6 mm across in 5 kPa, under the middle of the jaw (sim:FILE grasps the middle)."""
    path = tmp_path / "disc.toml"
    path.write_text('name = "review-disc"\nthickness_mm = 4.0\nsize_mm = [50.0, 24.0]\nmodulus_kpa = 5.0\n'
                    '[[inclusions]]\nshape = "disc"\ncenter_mm = [25.0, 12.0]\nradius_mm = 3.0\n'
                    'modulus_kpa = 40.0\n')
    return path


def raised_alerts(log) -> tuple[float, list[tuple[float, str, str]]]:
    """The log's duration and the alerts its writer raised: (t_s, kind, message), as the log stores them."""
    with open_recording(log) as rec:
        return rec.duration_s, [(e.data["t_s"], e.data["alert"], e.text) for e in rec.events
                                if e.kind == "alert" and e.data["state"] == "raised"]


def review(make_window, tmp_path, log):
    w = make_window(Backend(record_dir=tmp_path / "recordings"), source=f"log:{log}")
    assert w.mode == "review"
    items = [w.review.events.item(i).text() for i in range(w.review.events.count())]
    return w, items


def test_review_shows_the_markers_and_alerts_record_wrote(make_window, tmp_path, qtbot):
    log = tmp_path / "recorded.mcap"
    palpate("record", "--source", f"sim:{disc_phantom(tmp_path)}", "--duration", "4", "--out", str(log),
            "--marker-at", "1.5=scripted mark", "--marker-at", "3=second mark")
    duration, alerts = raised_alerts(log)
    assert any(kind == "stiff_spot" for _, kind, _ in alerts), alerts
    w, items = review(make_window, tmp_path, log)
    tl = w.review.timeline
    assert tl.duration_s == pytest.approx(duration, abs=0.01)
    assert [(round(t, 3), text) for t, text in tl.markers] == [(1.5, "scripted mark"), (3.0, "second mark")]
    # every raised alert at its t_s, within the log
    assert [(round(t, 3), text) for t, text in tl.alerts] == [(round(t, 3), text) for t, _, text in alerts]
    assert all(0.0 <= t <= duration for t, _ in tl.alerts + tl.markers)
    assert len(items) == len(alerts) + 2
    assert any(item.split()[:3] == ["1.50", "s", "scripted"] for item in items), items
    assert any("alert: stiff spot" in item for item in items), items
    # double-clicking a list entry seeks to its time on the same clock
    first_alert = next(i for i in range(len(items)) if "alert:" in items[i])
    w.review.events.itemDoubleClicked.emit(w.review.events.item(first_alert))
    assert w.review.logic.replay.position_s == pytest.approx(tl.alerts[0][0], abs=0.01)


def test_review_shows_the_alerts_simulate_wrote(make_window, tmp_path, qtbot):
    log = tmp_path / "artery.mcap"
    palpate("simulate", "--tissue", "artery-under-fat", "--position-mm", "32", "15", "--duration", "6",
            "--out", str(log))
    duration, alerts = raised_alerts(log)
    assert [kind for _, kind, _ in alerts].count("vessel") >= 1, alerts
    # simulate's alerts are the pipeline's on the log: analyze finds the same
    doc = json.loads(palpate("analyze", str(log), "--json"))
    assert [(round(a["t_s"], 3), a["message"]) for a in doc["alerts"] if a["state"] == "raised"] == [
        (round(t, 3), text) for t, _, text in alerts]
    w, items = review(make_window, tmp_path, log)
    tl = w.review.timeline
    assert [(round(t, 3), text) for t, text in tl.alerts] == [(round(t, 3), text) for t, _, text in alerts]
    assert all(0.0 <= t <= duration for t, _ in tl.alerts)
    vessels = [kind for _, kind, _ in alerts].count("vessel")
    assert sum("alert: vessel: pulse at" in item for item in items) == vessels, items
