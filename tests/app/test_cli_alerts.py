"""Alerts as a user meets them on the command line: simulate, emulate, record, analyze (real subprocesses)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.log import open_recording
from sim import defaults
from sim.forward import DEVICE_SERIAL, instance_id
from sim.phantoms import load_phantom
from sim.taxel_field import taxel_positions_mm

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, check=True, timeout=180, **kw):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, **kw)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def simulate_and_analyze(tmp_path, tissue, x, y, *extra, duration=5.0):
    out = tmp_path / f"{tissue}-{x:g}-{y:g}{'-'.join(extra)}.mcap"
    palpate("simulate", "--tissue", tissue, "--position-mm", str(x), str(y), "--duration", str(duration),
            "--out", str(out), *extra)
    return json.loads(palpate("analyze", str(out), "--json").stdout), out


def raised(doc, kind):
    return [a for a in doc["alerts"] if a["kind"] == kind and a["state"] == "raised"]


def nearest_taxel(x_jaw, y_jaw, point):
    x, y = taxel_positions_mm(defaults.device_info_like(None), x_jaw, y_jaw)
    d = np.hypot(x - point[0], y - point[1])
    return [int(i) for i in np.unravel_index(np.argmin(d), d.shape)]


def test_alert_records_are_complete_and_their_times_lie_in_the_log(tmp_path):
    doc, log = simulate_and_analyze(tmp_path, "liver-with-tumour", 20, 12)
    assert doc["alerts"]
    for a in doc["alerts"]:
        assert set(a) == {"kind", "state", "t_s", "device_time_s", "message", "taxels", "value", "location"}
        assert a["location"] is None or a["kind"] == "buried_lump"  # only a buried lump is placed
        assert a["state"] in ("raised", "cleared") and 0.0 <= a["t_s"] <= doc["duration_s"]
        assert isinstance(a["message"], str) and a["message"]
    # the log stores what the pipeline raised: the same edges, as events Review shows
    with open_recording(log) as rec:
        events = [e for e in rec.events if e.kind == "alert"]
    assert [(e.data["alert"], e.data["state"], e.text) for e in events] == [
        (a["kind"], a["state"], a["message"]) for a in doc["alerts"]]
    for e, a in zip(events, doc["alerts"], strict=True):
        assert e.data["t_s"] == pytest.approx(a["t_s"]) and e.time_s >= a["t_s"] - 1e-9


@pytest.mark.parametrize("tissue", ["liver-with-tumour", "bowel-segment", "breast-carcinoma"])
def test_a_stiff_spot_on_every_shipped_tumour_including_its_centre(tmp_path, tissue):
    ph = load_phantom(tissue)
    targets = {"liver-with-tumour": 0, "bowel-segment": 0, "breast-carcinoma": 1}
    inc = ph.inclusions[targets[tissue]]
    x, y = inc.center_mm
    doc, _ = simulate_and_analyze(tmp_path, tissue, x, y)
    spots = raised(doc, "stiff_spot")
    assert spots, doc["alerts"]
    assert nearest_taxel(x, y, inc.center_mm) in spots[0]["taxels"]
    assert spots[0]["t_s"] < 1.5 and not raised(doc, "vessel") and not raised(doc, "overforce")


@pytest.mark.parametrize("tissue", ["rubber-sample-1", "rubber-sample-2", "rubber-sample-6"])
def test_uniform_rubber_raises_no_stiff_spot_however_hard(tmp_path, tissue):
    doc, _ = simulate_and_analyze(tmp_path, tissue, 20, 10)  # the position
    assert not raised(doc, "stiff_spot") and not raised(doc, "vessel")
    hard = load_phantom(tissue).modulus_kpa >= 80
    assert bool(raised(doc, "stiff_tissue")) == hard  # a hard sheet gets the notice, and only that


def test_the_artery_raises_vessel_with_its_rate_and_the_same_band_without_a_pulse_does_not(tmp_path):
    doc, _ = simulate_and_analyze(tmp_path, "artery-under-fat", 32, 15, "--hold", duration=5.0)
    vessel = raised(doc, "vessel")
    assert vessel and vessel[0]["t_s"] < 0.3 + 3 / 1.2  # within three beats of the closed jaw
    assert vessel[0]["value"] == pytest.approx(72, abs=4) and f"{vessel[0]['value']:.0f}/min" in vessel[0]["message"]
    still = load_phantom("artery-under-fat").source
    text = Path(still).read_text().replace("pulse_kpa = 20.0", "pulse_kpa = 0.0")
    quiet = tmp_path / "artery-still.toml"
    quiet.write_text(text)
    doc, _ = simulate_and_analyze(tmp_path, str(quiet), 32, 15, "--hold", duration=5.0)
    assert not raised(doc, "vessel"), doc["alerts"]


def test_analyze_prints_every_alert_or_the_first_n_and_how_many_more(tmp_path):
    _, log = simulate_and_analyze(tmp_path, "liver-with-tumour", 20, 12, duration=6.0)
    n = len(json.loads(palpate("analyze", str(log), "--json").stdout)["alerts"])
    assert n >= 3
    text = palpate("analyze", str(log)).stdout
    lines = [ln for ln in text.splitlines() if re.match(r"^\s+\d+\.\d+ s (raised|cleared)", ln)]
    assert len(lines) == n and "more (see --json)" not in text
    text = palpate("analyze", str(log), "--alerts", "2").stdout
    lines = [ln for ln in text.splitlines() if re.match(r"^\s+\d+\.\d+ s (raised|cleared)", ln)]
    assert len(lines) == 2 and f"and {n - 2} more (see --json)" in text
    assert palpate("analyze", str(log), "--alerts", "-1", check=False).returncode == 2


def test_export_first_column_is_t_s_from_the_first_frame(tmp_path):
    _, log = simulate_and_analyze(tmp_path, "liver-with-tumour", 20, 12, duration=1.0)
    out = tmp_path / "w.csv"
    palpate("export", str(log), "--csv", str(out))
    header, first = out.read_text().splitlines()[:2]
    assert header.split(",")[:2] == ["t_s", "device_time_s"]
    assert 0.0 < float(first.split(",")[0]) < 0.1


# ------------------------------------------------------------------ the emulator and record

def start_emulator(link, *args):
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", str(link), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 60
    while not os.path.islink(link):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "emulator did not create its link"
        time.sleep(0.05)
    return proc


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=20)


def record(link, out, *args, stdin_lines=(), duration=4.0):
    proc = subprocess.Popen([sys.executable, "-m", "app", "record", "--port", str(link), "--out", str(out),
                             "--duration", str(duration), *args], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0 + duration / 2)  # typed while it records (the import takes a while under load)
    for line in stdin_lines:
        proc.stdin.write(line + "\n")
    proc.stdin.flush()
    out_text, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    return out_text, err


def test_the_default_emulator_is_calm_and_record_keeps_its_markers(tmp_path):
    link = tmp_path / "sensor"
    emu = start_emulator(link)
    try:
        out = tmp_path / "calm.mcap"
        text, err = record(link, out, "--marker-at", "1.5=scripted mark", stdin_lines=["probe on the liver"])
    finally:
        stop(emu)
    assert "0 alerts raised" in text  # the one warning: the shipped calibration is another device's
    assert [w for w in err.splitlines() if "warning" in w] == [w for w in err.splitlines() if "warning: calibration" in w]
    doc = json.loads(palpate("analyze", str(out), "--json").stdout)
    assert not raised(doc, "overforce") and not doc["alerts"]
    assert 2.0 < doc["frame_stats"]["max_grasp_force_n"] < 12.0  # a few newtons, under the limit
    with open_recording(out) as rec:
        markers = {e.text: e for e in rec.events if e.kind == "marker"}
        # the device file's model, simulated instance DEVICE_SERIAL (its films' own fixed pattern)
        assert rec.info.device_id == instance_id("palpate-16x8-default", DEVICE_SERIAL)
    assert set(markers) == {"scripted mark", "probe on the liver"}
    assert markers["scripted mark"].data["t_s"] == 1.5
    assert abs(markers["scripted mark"].time_s - 1.5) < 0.25
    assert 0.0 < markers["probe on the liver"].time_s <= doc["duration_s"]


def test_an_emulated_tumour_is_recorded_as_alert_events_and_force_n_asks_for_overforce(tmp_path):
    link = tmp_path / "sensor"
    emu = start_emulator(link, "--tissue", "liver-with-tumour", "--position-mm", "20", "12", "--force-n", "14",
                         "--vibration-n", "1")
    try:
        out = tmp_path / "tumour.mcap"
        text, _ = record(link, out, duration=5.0)
    finally:
        stop(emu)
    raised_n = int(re.search(r"(\d+) alerts raised", text).group(1))
    assert raised_n >= 2
    with open_recording(out) as rec:
        events = [e for e in rec.events if e.kind == "alert"]
        duration = rec.duration_s
    kinds = {e.data["alert"] for e in events if e.data["state"] == "raised"}
    assert {"stiff_spot", "overforce"} <= kinds
    # every edge on the log's timeline; a lost sensor is raised by silence, so after the last frame
    # (a stall under load) it may come later than the frames, never before them
    timeline = [(e.data["alert"], e.data["state"], e.data["t_s"]) for e in events]
    assert all(0.0 <= t <= duration or (kind == "sensor_lost" and t > duration)
               for kind, _state, t in timeline), (timeline, duration)
    over = next(e for e in events if e.data["alert"] == "overforce" and e.data["state"] == "raised")
    assert f"grasp force {over.data['value']:.1f} N, above the 12 N limit" == over.text


@pytest.mark.parametrize("args, needle", [
    (["--position-mm", "500", "500"], "--position-mm 500 500: the jaw touches no tissue"),
    (["--synthetic", "--tissue", "liver-with-tumour"], "--synthetic"),
    (["--force-n", "2", "--vibration-n", "3"], "--vibration-n 3 must not exceed --force-n 2"),
    (["--force-n", "-1"], "--force-n"),
    (["--tissue", "no-such-tissue"], "no-such-tissue"),
])
def test_emulate_option_errors_are_one_line(tmp_path, args, needle):
    proc = palpate("emulate", "--link", str(tmp_path / "x"), "--duration", "1", *args, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
    assert not os.path.lexists(tmp_path / "x")


def test_record_refuses_a_marker_after_its_duration(tmp_path):
    proc = palpate("record", "--port", str(tmp_path / "none"), "--duration", "2", "--marker-at", "3=late",
                   "--out", str(tmp_path / "x.mcap"), check=False)
    assert proc.returncode == 2 and "--marker-at 3=late: after the end of the recording" in proc.stderr
    proc = palpate("record", "--port", str(tmp_path / "none"), "--marker-at", "soon", check=False)
    assert proc.returncode == 2 and "--marker-at" in proc.stderr
