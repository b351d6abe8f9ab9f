"""What was used is what was recorded: every source kind, with a device file and a calibration that
are not the shipped ones, leaves a log that embeds those bytes and says where they came from.

Read back with the ``mcap`` library itself (not Palpate's reader) and with ``palpate info``. The
window's recordings are checked too: it used to embed the shipped files whatever it ran with.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from devices.emulator import Emulator
from feedback.calibration import default_calibration_path
from feedback.device_config import DEFAULT_DEVICE
from resources import resource_path
from tests.lsl.conftest import lsl_env, start_outlet

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, timeout=120, check=True):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=lsl_env())
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture
def files(tmp_path):
    """A device file (the shipped one under another id, with a note) and another calibration."""
    device = tmp_path / "trial-device.toml"
    text = Path(DEFAULT_DEVICE).read_text()
    assert 'id = "palpate-16x8-default"' in text
    device.write_text("# trial rig 7, bench-checked\n"
                      + text.replace('id = "palpate-16x8-default"', 'id = "trial-rig-7"'))
    calibration = tmp_path / "trial-calibration.toml"
    calibration.write_bytes(resource_path("calibration", "paper-prototype.toml").read_bytes())
    assert calibration.read_bytes() != default_calibration_path().read_bytes()
    return device, calibration


def mcap_contents(path):
    """Attachments and metadata as the ``mcap`` library reads them."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return attachments, metadata


def check_log(log, device, calibration, origin_device, origin_calibration):
    attachments, metadata = mcap_contents(log)
    assert attachments["device_file"] == device.read_bytes()
    assert attachments["calibration_file"] == calibration.read_bytes()
    assert metadata["palpate.files"]["device_file"] == origin_device
    assert metadata["palpate.files"]["calibration_file"] == origin_calibration
    d = json.loads(palpate("info", str(log), "--json").stdout)
    assert d["complete"] and d["frames"] > 0
    assert d["device"]["device_file_origin"] == origin_device
    assert d["device"]["device_file_sha256"] == hashlib.sha256(device.read_bytes()).hexdigest()
    assert d["calibration"]["origin"] == origin_calibration
    assert d["calibration"]["sha256"] == hashlib.sha256(calibration.read_bytes()).hexdigest()
    text = palpate("info", str(log)).stdout
    assert f"from {origin_device}" in text and f"from {origin_calibration}" in text
    # analyze (and a review) read with the embedded files
    a = json.loads(palpate("analyze", str(log), "--json").stdout)
    assert (a["device_file"], a["calibration"]) == ("embedded", "embedded")


def test_a_simulated_source(tmp_path, files):
    device, calibration = files
    log = tmp_path / "sim.mcap"
    palpate("record", "--source", "sim:liver-with-tumour", "--device-file", str(device),
            "--calibration", str(calibration), "--out", str(log), "--duration", "1")
    check_log(log, device, calibration, str(device.absolute()), str(calibration.absolute()))
    with open(log, "rb") as f:  # the simulator simulates the device the pipeline reads with
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert meta["palpate.device"]["device_id"].startswith("trial-rig-7")  # (its serial number after it)


def test_a_serial_sensor_on_a_pty(tmp_path, files):
    device, calibration = files
    log = tmp_path / "serial.mcap"
    with Emulator(str(tmp_path / "sensor")) as emu:
        emu.start()
        palpate("record", "--port", str(tmp_path / "sensor"), "--device-file", str(device),
                "--calibration", str(calibration), "--out", str(log), "--duration", "1")
    check_log(log, device, calibration, str(device.absolute()), str(calibration.absolute()))


def test_an_lsl_stream(tmp_path, files, stream_name, stop_procs):
    device, calibration = files
    log = tmp_path / "lsl.mcap"
    stop_procs.append(start_outlet(stream_name, 16, 8, 1000.0, seconds=30))
    palpate("record", "--source", f"lsl:{stream_name}", "--device-file", str(device),
            "--calibration", str(calibration), "--out", str(log), "--duration", "1")
    check_log(log, device, calibration, str(device.absolute()), str(calibration.absolute()))


def test_a_log_keeps_the_files_it_was_read_with(tmp_path, files):
    """A log replayed into a new log: the new one embeds the files the first embeds (what its
    pipeline read with), and says it took them from it; files given for a log are refused."""
    device, calibration = files
    first = tmp_path / "first.mcap"
    palpate("record", "--source", "sim:liver-with-tumour", "--device-file", str(device),
            "--calibration", str(calibration), "--out", str(first), "--duration", "1")
    again = tmp_path / "again.mcap"
    palpate("record", "--source", f"log:{first}", "--out", str(again))
    check_log(again, device, calibration, f"embedded in {first} (from {device.absolute()})",
              f"embedded in {first} (from {calibration.absolute()})")
    refused = palpate("record", "--source", f"log:{first}", "--calibration", str(calibration),
                      "--out", str(tmp_path / "x.mcap"), check=False)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "--calibration" in refused.stderr and not (tmp_path / "x.mcap").exists()


def test_the_window_records_with_the_files_it_runs_with(make_window, qtbot, tmp_path, files):
    """``gui --device-file D --calibration C``: Monitor's recording embeds D and C (it embedded
    the shipped ones), and Review of that log reads with them."""
    from app.backend import Backend

    device, calibration = files
    w = make_window(Backend(record_dir=tmp_path / "rec", seed=2, device_file=device,
                            calibration=calibration), source="sim:liver-with-tumour")
    qtbot.waitUntil(lambda: w.session.info is not None and w.session.frames_read > 200, timeout=20000)
    path = w.monitor.logic.set_recording(True)
    qtbot.waitUntil(lambda: w.session.recorder.frames > 500, timeout=20000)
    assert w.monitor.logic.set_recording(False) == path
    check_log(path, device, calibration, str(device.absolute()), str(calibration.absolute()))
    w.review.logic.open_log(str(path))
    assert w.session.files.calibration.data == calibration.read_bytes()
    assert w.session.files.device.data == device.read_bytes()
    qtbot.waitUntil(lambda: w.session.pipeline is not None, timeout=10000)
    assert w.session.pipeline.curve is w.session.files.curve
