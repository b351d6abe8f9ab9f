"""Thickness from the jaw gap through the command line: measured when the log has one, assumed when not."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, LogWriter, open_recording
from devices.types import FrameBlock

PALPATE = str(Path(sys.executable).with_name("palpate"))


def run(*args):
    proc = subprocess.run([PALPATE, *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def sheet(tmp_path, modulus, thickness, *extra):
    ph = tmp_path / f"sheet-{modulus}-{thickness}.toml"
    ph.write_text(f'name = "sheet"\nthickness_mm = {thickness}\nsize_mm = [60.0, 30.0]\nmodulus_kpa = {modulus}\n')
    log = tmp_path / f"sheet-{modulus}-{thickness}.mcap"
    run("simulate", "--tissue", str(ph), "--position-mm", "30", "15", "--duration", "4", "--out", str(log),
        *extra)
    return log


@pytest.mark.parametrize("modulus,thickness", [(9.0, 3.5), (60.0, 5.5)])
def test_repeated_grasps_measure_the_thickness_where_the_jaw_touched(tmp_path, modulus, thickness):
    # the default grasp lifts the jaw 5 mm off the tissue between squeezes and squeezes it to a
    # fraction of its thickness: neither the open nor the squeezed gap is the tissue's thickness
    log = sheet(tmp_path, modulus, thickness)
    with open_recording(log) as rec:
        _, gaps = rec.jaw_track
    assert gaps.max() > thickness + 4.0 and gaps.min() < 0.9 * thickness
    doc = json.loads(run("analyze", str(log), "--json"))
    assert doc["thickness"]["measured"]
    assert doc["thickness"]["mm"] == pytest.approx(thickness, rel=0.02)
    read = [t["modulus_kpa"] for t in doc["taxels"] if t["modulus_kpa"] is not None]
    assert len(read) == 128 and abs(np.median(read) / modulus - 1) < 0.15
    assert "thickness measured" in run("analyze", str(log))


def test_without_a_jaw_gap_the_thickness_is_assumed_and_the_interval_says_so(tmp_path):
    log = sheet(tmp_path, 40.0, 5.0, "--hold")
    bare = tmp_path / "no-gap.mcap"
    with open_recording(log) as rec:  # the same frames, as from a device that sends no JAW packets
        atts = {k: ("application/toml", rec.attachments[k].data) for k in (DEVICE_ATTACHMENT, CALIBRATION_ATTACHMENT)}
        with LogWriter(bare, rec.info, source="no jaw encoder", attachments=atts) as w:
            for block, _t in rec.blocks():
                w.write_block(FrameBlock(block.info, block.counts, block.seq, block.device_time_us,
                                         block.host_time_s))
    text = run("analyze", str(bare))
    assert "thickness assumed 3.0 +- 1.0 mm" in text
    doc = json.loads(run("analyze", str(bare), "--json"))
    assert doc["thickness"]["measured"] is False and doc["thickness"]["mm"] == 3.0
    taxels = [t for t in doc["taxels"] if t["modulus_kpa"] is not None]
    read = np.median([t["modulus_kpa"] for t in taxels])
    # the shipped device's ratio does not depend on thickness (its calibration measured so: law none),
    # so the assumed 3 mm costs nothing here; a device with a thickness law is tested in
    # tests/feedback/test_reading.py
    assert doc["thickness_law"]["kind"] == "none"
    assert read == pytest.approx(40.0, rel=0.1)
    assert np.mean([t["lo_kpa"] <= 40.0 <= t["hi_kpa"] for t in taxels]) >= 0.95


def test_the_jaw_gap_crosses_the_serial_link_into_a_recording_and_its_replay(tmp_path):
    # emulate streams the simulator's jaw gap as JAW packets over a real pty; record stores it as jaw
    # events; analyze inverts with the thickness measured from it; replay hands it back with the frames
    from sim.replay import ReplaySource

    ph = tmp_path / "sheet.toml"
    ph.write_text('name = "sheet"\nthickness_mm = 4.5\nsize_mm = [60.0, 30.0]\nmodulus_kpa = 25.0\n')
    link = tmp_path / "sensor"
    emu = subprocess.Popen([PALPATE, "emulate", "--link", str(link), "--tissue", str(ph), "--duration", "30"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 20
        while not link.exists() and time.monotonic() < end:
            time.sleep(0.05)
        assert link.exists(), "no emulator link"
        log = tmp_path / "serial.mcap"
        run("record", "--port", str(link), "--duration", "6", "--out", str(log))
    finally:
        emu.terminate()
        emu.wait(timeout=10)
    with open_recording(log) as rec:
        assert rec.info.device_id.endswith("-sn13")  # the simulated device names itself in its HELLO
        t, gaps = rec.jaw_track
        # lifted 5 mm, as the simulated encoder reads it (its own offset, within 3 of its 0.05 mm sd)
        assert gaps.size > 100 and gaps.max() == pytest.approx(4.5 + 5.0, abs=0.15)
        assert gaps.min() < 0.8 * 4.5  # and squeezed
    doc = json.loads(run("analyze", str(log), "--json"))
    assert doc["thickness"]["measured"] and doc["thickness"]["mm"] == pytest.approx(4.5, rel=0.02)
    read = [t["modulus_kpa"] for t in doc["taxels"] if t["modulus_kpa"] is not None]
    assert len(read) == 128 and abs(np.median(read) / 25.0 - 1) < 0.15
    src = ReplaySource(log, speed=10.0)
    src.start()
    try:
        replayed, end = [], time.monotonic() + 20
        while sum(len(b) for b in replayed) < 3000 and time.monotonic() < end:
            block = src.read(timeout=0.2)
            if block is not None:
                replayed.append(block)
    finally:
        src.stop()
    gap = np.concatenate([b.jaw_gap_mm for b in replayed if b.jaw_gap_mm is not None])
    assert np.nanmax(gap) == pytest.approx(gaps.max()) and np.nanmin(gap) < 0.8 * 4.5
