"""Thickness from the jaw gap through the command line: measured when the log has one, assumed when not."""

import json
import subprocess
import sys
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
    assert read == pytest.approx(40.0 * 3.0 / 5.0, rel=0.1)  # inverted as 3 mm: 3/5 of the truth
    # but the interval carries the assumed thickness's uncertainty and still contains the truth
    assert np.mean([t["lo_kpa"] <= 40.0 <= t["hi_kpa"] for t in taxels]) >= 0.95
