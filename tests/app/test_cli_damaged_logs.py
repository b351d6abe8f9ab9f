"""Damaged and torn logs through the commands a user runs: nothing lost silently.

A 5000-frame log from `palpate simulate`, damaged on disk; a log from `palpate record`
killed with SIGKILL; `info`, `analyze`, `export` and `repair` as subprocesses.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from devices.emulator import Emulator

ROOT = Path(__file__).resolve().parents[2]
N = 5000


def palpate(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("damaged") / "clean.mcap"
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "20", "12",
                   "--duration", "5", "--out", str(path))
    assert proc.returncode == 0, proc.stderr
    return path


def flipped(src: Path, dst: Path, where: list[float], n: int = 16) -> Path:
    data = bytearray(src.read_bytes())
    for w in where:
        at = int(w * len(data))
        for i in range(n):
            data[at + i] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_16_flipped_bytes_are_counted_by_info_analyze_and_export(log, tmp_path):
    bad = flipped(log, tmp_path / "bad.mcap", [0.5])
    info = json.loads(palpate("info", str(bad), "--json").stdout)
    assert info["intact"] is False and info["complete"] is True
    assert info["lost_frames"] > 0 and info["frames"] + info["lost_frames"] == N
    assert info["lost_frames_exact"] and info["damaged_chunks"] >= 1
    text = palpate("info", str(bad)).stdout
    assert "DAMAGED" in text and f"{info['lost_frames']} lost of {N} written" in text
    proc = palpate("analyze", str(bad), "--json")
    assert proc.returncode == 0 and "warning" in proc.stderr and "frames lost" in proc.stderr
    an = json.loads(proc.stdout)
    assert an["intact"] is False and an["frames"] + an["lost_frames"] == N
    assert an["frames"] == info["frames"] and an["gaps"] >= 1  # the hole shows as a gap
    assert an["missing_frames"] >= an["lost_frames"]
    out = tmp_path / "bad.csv"
    proc = palpate("export", str(bad), "--csv", str(out), "--per", "frame")
    assert proc.returncode == 1, proc.stderr
    warning = proc.stderr.strip().splitlines()
    assert len(warning) == 1 and "warning" in warning[0] and str(info["lost_frames"]) in warning[0]
    with open(out, newline="") as f:
        assert sum(1 for _ in csv.reader(f)) - 1 == info["frames"]
    clean = json.loads(palpate("info", str(log), "--json").stdout)
    assert clean["intact"] and clean["frames"] == N and clean["lost_frames"] == 0
    assert clean["lsl_times"] is False  # a simulated log: no LSL time stamps
    assert palpate("export", str(log), "--csv", str(tmp_path / "ok.csv")).returncode == 0


def test_flips_in_several_places_and_a_cut_mid_chunk(log, tmp_path):
    several = flipped(log, tmp_path / "several.mcap", [0.2, 0.45, 0.7], n=4)
    d = json.loads(palpate("info", str(several), "--json").stdout)
    assert d["frames"] + d["lost_frames"] == N and d["lost_frames_exact"]
    assert d["damaged_chunks"] == len(d["losses"]) >= 2
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.62)])
    d = json.loads(palpate("info", str(cut), "--json").stdout)
    assert d["intact"] is False and d["complete"] is False and not d["lost_frames_exact"]
    assert d["unknown"] and d["frames"] + d["lost_frames"] <= N and d["frames"] > 0
    an = json.loads(palpate("analyze", str(cut), "--json").stdout)
    assert an["frames"] == d["frames"] and an["lost_frames"] == d["lost_frames"]
    assert "cannot be known" in palpate("info", str(cut)).stdout


def test_a_killed_record_is_repaired_into_a_log_any_mcap_reader_reads_whole(tmp_path):
    link = tmp_path / "sensor"
    out = tmp_path / "killed.mcap"
    with Emulator(str(link)):
        proc = subprocess.Popen([sys.executable, "-m", "app", "record", "--port", str(link),
                                 "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        deadline = time.monotonic() + 60  # the emulator builds its tissue first: 10-20 s on a loaded host
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 400_000):
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=20)
    assert out.exists(), "record wrote nothing in 60 s: the emulator never streamed"
    with open(out, "rb") as f:  # a torn log: the mcap library cannot read it as it is
        with pytest.raises(Exception):  # noqa: B017 - any of its errors
            list(make_reader(f).iter_messages())
    torn = json.loads(palpate("info", str(out), "--json").stdout)
    assert torn["complete"] is False and torn["intact"] is False and torn["frames"] > 500
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    fixed = tmp_path / "fixed.mcap"
    proc = palpate("repair", str(out), "--out", str(fixed), "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert hashlib.sha256(out.read_bytes()).hexdigest() == digest  # LOG untouched
    assert report["frames"] == torn["frames"]
    frames, kinds = 0, []
    with open(fixed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for _s, channel, message in reader.iter_messages():
            if channel.topic == "/palpate/frames":
                frames += int(np.frombuffer(message.data, "<u4", 1, 6)[0])
            else:
                kinds.append(json.loads(message.data)["kind"])
        assert reader.get_summary().statistics.message_count > 0
        names = {a.name for a in reader.iter_attachments()}
    assert frames == torn["frames"] and "repair" in kinds and "state" in kinds
    assert names == {"device_file", "calibration_file"}
    d = json.loads(palpate("info", str(fixed), "--json").stdout)
    assert d["intact"] and d["complete"] and d["frames"] == torn["frames"]
    assert d["repaired"]["from"].endswith("killed.mcap")
    assert palpate("analyze", str(fixed), "--json").returncode == 0
    again = palpate("repair", str(out), "--out", str(fixed))  # never written over
    assert again.returncode == 2 and "already exists" in again.stderr
