"""``palpate igtl`` read by an OpenIGTLink client written apart (tests/igtl/igtl_client.py)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from devices.emulator import default_info
from feedback.device_config import DEFAULT_DEVICE, load_device_config
from tests.igtl.igtl_client import read_image, read_sensor, read_string, receive_all
from tests.lsl.conftest import ROOT, lsl_env, palpate
from tests.lsl.test_stream import sim_log  # noqa: F401 - the fixture: 3 s of synthetic tissue, a marker
from tests.map_checks import assert_medians_are_analyze


def start_igtl(*args) -> tuple[subprocess.Popen, int]:
    """``palpate igtl ... --port 0`` started, and the port it says it serves on."""
    proc = subprocess.Popen([sys.executable, "-m", "app", "igtl", *args, "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env=lsl_env())
    line = proc.stderr.readline()
    found = re.search(r" on 127\.0\.0\.1:(\d+) ", line)
    assert found, line + proc.stderr.read()
    return proc, int(found.group(1))


def test_igtl_of_a_log_serves_what_analyze_reads(sim_log):  # noqa: F811 - the fixture
    analysis = json.loads(palpate("analyze", str(sim_log), "--json").stdout)
    rows, cols = analysis["rows"], analysis["cols"]
    pitch_mm = load_device_config(DEFAULT_DEVICE).info.pitch_mm
    assert pitch_mm != default_info().pitch_mm
    proc, port = start_igtl("--source", f"log:{sim_log}", "--json")
    try:
        second: list = []
        late = threading.Thread(target=lambda: (time.sleep(1.0), second.extend(receive_all(port))))
        late.start()  # a second client, while the first is being served
        messages = receive_all(port)  # the log plays once a client is connected
        late.join(60)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["connections"] == 2 and summary["messages_skipped"] == 0

    images = [m for m in messages if m.type_name == "IMAGE"]
    sensors = [m for m in messages if m.type_name == "SENSOR"]
    strings = [m for m in messages if m.type_name == "STRING"]
    assert {m.device_name for m in images} == {"PalpateMap"}
    assert {m.device_name for m in sensors} == {"PalpateForce"}
    # every map of the log, then one "no data" map at its end; one force reading per map
    assert len(images) == len(sensors) == analysis["maps"] + 1 == summary["maps"]
    grids = []
    for m in images:
        img = read_image(m.body)
        assert img.size_ijk == (cols, rows, 1) and img.subvolume_offset == (0, 0, 0)
        assert (img.scalar_type, img.coordinate) == (10, 1)
        # the pitch of the device file the log embeds (the pipeline's), not the frames' HELLO's 2.5 mm
        np.testing.assert_allclose(img.columns_ijk, np.diag([pitch_mm] * 3))
        grids.append(img.values[0])
    grids = np.array(grids)
    force = np.array([read_sensor(m.body)[1][0] for m in sensors])
    assert {read_sensor(m.body)[0] for m in sensors} == {(0x0B << 54) | (1 << 50)}  # newton
    live = np.isfinite(force)
    assert live[:-1].all() and not live[-1] and np.isnan(grids[-1]).all()
    assert_medians_are_analyze(grids[live], analysis)
    assert np.nanmax(force) == pytest.approx(analysis["frame_stats"]["max_grasp_force_n"], rel=1e-4)

    # stamps: wall-clock time of each map's arrival, in order, about a hop apart
    stamps = np.array([m.timestamp_s for m in images])
    assert abs(stamps[0] - time.time()) < 120 and np.all(np.diff(stamps) >= 0)
    assert np.median(np.diff(stamps[live])) == pytest.approx(analysis["frame_stats"]["hop_frames"] / 1000,
                                                             rel=0.3)
    # events: the log's marker and the alert edges analyze finds, each one strict JSON
    events = [json.loads(read_string(m.body)) for m in strings]
    assert {m.device_name for m in strings} == {"PalpateEvents"}
    assert [e["text"] for e in events if e["kind"] == "marker"] == ["probe on the bump"]
    raised = [(e["alert"], e["active"]) for e in events if e["kind"] == "alert"]
    assert raised[:len(analysis["alerts"])] == [(a["kind"], a["state"] == "raised")
                                                for a in analysis["alerts"]]

    # the second client got the same messages, from where it joined (all of them, on a machine so
    # loaded that the log had not begun a second after the first client)
    assert 0 < len(second) <= len(messages)
    tail = messages[-len(second):]
    assert [(m.type_name, m.body) for m in second] == [(m.type_name, m.body) for m in tail]


def test_igtl_refuses_a_bad_port_and_a_busy_one(tmp_path):
    bad = palpate("igtl", "--source", "sim:liver-with-tumour", "--port", "70000", check=False)
    assert bad.returncode == 2 and "--port: must be a whole number in 0..65535: '70000'" in bad.stderr and "Traceback" not in bad.stderr
    proc, port = start_igtl("--source", "sim:liver-with-tumour", "--duration", "30")
    try:
        busy = palpate("igtl", "--source", "sim:liver-with-tumour", "--port", str(port), check=False)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert busy.returncode == 2, busy.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in busy.stderr and "Traceback" not in busy.stderr
    assert len(busy.stderr.strip().splitlines()) == 1


def test_igtl_warns_of_a_calibration_made_for_another_device(tmp_path):
    """As record, stream and the window do: one line naming the calibration and both devices."""
    from resources import resource_path

    shipped = resource_path("calibration", "default.toml").read_text()
    other = tmp_path / "other.toml"
    other.write_text(shipped.replace('device_id = "palpate-16x8-default-sn13"\ndata',
                                     'device_id = "palpate-16x8-default-sn7"\ndata'))
    assert other.read_text() != shipped
    out = palpate("igtl", "--source", "sim:liver-with-tumour", "--calibration", str(other), "--port", "0",
                  "--duration", "2", check=False)
    assert out.returncode == 0, out.stderr
    said = [line for line in out.stderr.splitlines() if "warning: calibration other.toml" in line]
    assert len(said) == 1 and said[0].startswith("palpate igtl: warning: calibration other.toml was made for "
                                                 "device palpate-16x8-default-sn7"), out.stderr
