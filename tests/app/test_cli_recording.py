"""The log commands as a user runs them: record from a pty sensor, info, analyze, export."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.emulator import Emulator, SyntheticGenerator, default_info
from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, LogWriter, open_recording
from devices.types import FrameBlock
from feedback.calibration import default_calibration_path
from feedback.device_config import DEFAULT_DEVICE
from sim.analysis import LogAnalysis, pipeline_for_recording
from sim.replay import ReplaySource

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, check=True, timeout=120):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory):
    """3 s of the emulator's synthetic tissue (a hard bump), with the shipped device and calibration."""
    info = default_info()
    gen = SyntheticGenerator(info, seed=1)
    n = 3000
    counts = gen.generate(n)
    seq = np.arange(n, dtype=np.uint32)
    seq[2000:] += 40  # 40 frames lost at 2.0 s
    dev = seq.astype(np.uint64) * 1000
    block = FrameBlock(info, counts, seq, dev, 50.0 + seq / 1000.0)
    path = tmp_path_factory.mktemp("cli") / "synthetic.mcap"
    attachments = {DEVICE_ATTACHMENT: ("application/toml", Path(DEFAULT_DEVICE).read_bytes()),
                   CALIBRATION_ATTACHMENT: ("application/toml", default_calibration_path().read_bytes())}
    with LogWriter(path, info, source="test synthetic", attachments=attachments) as w:
        for a in range(0, n, 64):
            w.write_block(block.slice(a, min(a + 64, n)))
        w.write_event("marker", "done")
    return path, block


def test_info_json_contract(synthetic_log):
    path, block = synthetic_log
    d = json.loads(palpate("info", str(path), "--json").stdout)
    assert d["frames"] == 3000 and d["complete"] is True and d["recovered_frames"] == 0
    assert d["duration_s"] == pytest.approx(3.040)
    assert (d["rows"], d["cols"], d["pitch_mm"]) == (16, 8, 2.5)
    assert d["calibration"]["bytes"] == len(default_calibration_path().read_bytes())
    assert d["gap_count"] == 1 and d["missing_frames"] == 40
    assert d["gaps"] == [{"start_s": 2.0, "duration_s": 0.04, "missing_frames": 40}]
    assert d["markers"] == 1 and d["corrupt"] == 0
    assert d["intact"] is True and d["lost_frames"] == 0 and d["written_frames"] == 3000
    assert d["damaged_chunks"] == 0 and d["losses"] == [] and d["software"].startswith("palpate ")
    text = palpate("info", str(path)).stdout
    assert "complete, intact" in text and "3000 frames" in text and "16 x 8" in text
    assert palpate("info", str(path), "--verify").stdout == text  # --verify is the default now


def test_analyze_json_contract(synthetic_log):
    path, _ = synthetic_log
    d = json.loads(palpate("analyze", str(path), "--json").stdout)
    assert d["device_file"] == "embedded" and d["calibration"] == "embedded"
    taxels = d["taxels"]
    assert len(taxels) == 128
    assert {(t["row"], t["col"]) for t in taxels} == {(r, c) for r in range(16) for c in range(8)}
    for t in taxels:
        assert set(t) >= {"row", "col", "modulus_kpa", "class", "flag"}
        if t["flag"]:
            assert t["modulus_kpa"] is None and t["class"] is None
        else:
            assert t["modulus_kpa"] > 0 and isinstance(t["class"], str)
    readings = [t for t in taxels if not t["flag"]]
    assert len(readings) > 20
    # the synthetic bump is stiffest at 60 % of the jaw's length, mid width
    stiffest = max(readings, key=lambda t: t["modulus_kpa"])
    assert 8 <= stiffest["row"] <= 11 and 3 <= stiffest["col"] <= 4
    assert d["frame_stats"]["frames"] == 3000 and d["maps"] > 50
    assert d["intact"] is True and d["frames"] == 3000 and d["lost_frames"] == 0
    assert d["gaps"] == 1 and d["missing_frames"] == 40
    assert isinstance(d["alerts"], list)
    text = palpate("analyze", str(path)).stdout
    assert "median modulus" in text and "classes:" in text


def test_replay_through_the_pipeline_equals_analyze(synthetic_log):
    path, _ = synthetic_log
    expected = json.loads(palpate("analyze", str(path), "--json").stdout)
    with open_recording(path) as rec:
        pipeline, _sources = pipeline_for_recording(rec)
        analysis = LogAnalysis(pipeline)
        src = ReplaySource(rec, speed=10.0)
        src.start()
        got = 0
        end = time.monotonic() + 20
        while got < rec.frames and time.monotonic() < end:
            block = src.read(0.05)  # blocks cut however the replay timing cuts them
            if block is not None:
                analysis.feed(block)
                got += len(block)
        src.stop()
    result = analysis.result()
    assert got == 3000
    assert result["taxels"] == expected["taxels"]
    assert result["alerts"] == expected["alerts"]
    assert result["maps"] == expected["maps"]
    assert result["frame_stats"] == expected["frame_stats"]


def test_export_per_frame_and_per_window(synthetic_log, tmp_path):
    path, block = synthetic_log
    out = tmp_path / "frames.csv"
    palpate("export", str(path), "--csv", str(out), "--per", "frame")
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert header[:4] == ["t_s", "frame", "seq", "device_time_us"] and len(header) == 4 + 256
    assert len(body) == 3000
    assert int(body[2500][1]) == 2500 and int(body[2500][2]) == int(block.seq[2500])
    assert int(body[2500][3]) == int(block.device_time_us[2500])
    assert [int(x) for x in body[2500][4:]] == block.counts[2500].reshape(-1).tolist()
    assert float(body[2000][0]) == pytest.approx(2.040)  # t_s, seconds from the first frame, gap included
    win = tmp_path / "windows.csv"
    palpate("export", str(path), "--csv", str(win))
    with open(win, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) % 128 == 0 and len(rows) > 128 * 50
    assert list(rows[0])[:2] == ["t_s", "device_time_s"]
    assert {"row", "col", "modulus_kpa", "class", "flag"} <= set(rows[0])


@pytest.mark.parametrize("content, needle", [
    (None, "no such recording"),
    (b"", "empty file"),
    (b"PK\x03\x04 this is a zip, not a log" * 20, "not an MCAP"),
    (b"\x89MCAP0\r\n\x01\x10\x00", "beyond recovery"),
])
def test_bad_logs_are_one_line_exit_2(tmp_path, content, needle):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    commands = [["info", str(path)]]
    if needle == "not an MCAP":  # every log command takes the same path to open a log
        commands += [["analyze", str(path), "--json"],
                     ["export", str(path), "--csv", str(tmp_path / "x.csv")]]
    for command in commands:
        proc = palpate(*command, check=False)
        assert proc.returncode == 2, proc.stdout
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert "bad.mcap" in lines[0] and needle in lines[0]
    assert not (tmp_path / "x.csv").exists()


def test_record_from_a_pty_sensor(tmp_path):
    link = tmp_path / "sensor"
    out = tmp_path / "rec.mcap"
    with Emulator(str(link)) as emu:
        emu.start()
        proc = palpate("record", "--port", str(link), "--out", str(out), "--duration", "1.0")
    assert "wrote" in proc.stdout and str(out) in proc.stdout
    # the emulator is the shipped device's shape and rate; it is not the device the shipped calibration was
    # made for (palpate-16x8-default-sn13), which is said in one line of its own
    others = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert others == ["palpate record: warning: calibration default.toml was made for device "
                      "palpate-16x8-default-sn13, not for this sensor, palpate-emulator: its films differ; "
                      "calibrate this sensor (palpate calibrate --device-id palpate-emulator)"], proc.stderr
    d = json.loads(palpate("info", str(out), "--json").stdout)
    assert d["complete"] and d["frames"] >= 500
    assert 0.9 <= d["duration_s"] <= 1.5
    assert d["device"]["device_id"] == "palpate-emulator" and d["calibration"] is not None
    with open_recording(out) as rec:
        states = [e.data["state"] for e in rec.events if e.kind == "state"]
        assert "streaming" in states
        b = rec.read()
        assert np.all(np.diff(b.device_time_us.astype(np.int64)) > 0)


def test_record_errors_are_one_line(tmp_path):
    proc = palpate("record", "--port", str(tmp_path / "no-such-port"), "--out", str(tmp_path / "x.mcap"),
                   "--duration", "1", check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "no-such-port" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.mcap").exists()
    proc = palpate("record", "--port", "/dev/null", "--duration", "-1", check=False)
    assert proc.returncode == 2 and "--duration" in proc.stderr


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_record_until_interrupted_closes_the_log_cleanly(tmp_path, sig):
    import signal

    link = tmp_path / "sensor"
    out = tmp_path / "int.mcap"
    with Emulator(str(link)) as emu:
        emu.start()
        proc = subprocess.Popen([sys.executable, "-m", "app", "record", "--port", str(link),
                                 "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60  # the emulator builds its tissue first: 10-20 s on a loaded host
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20_000):
            time.sleep(0.05)
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 0, stderr
    assert "wrote" in stdout
    d = json.loads(palpate("info", str(out), "--json").stdout)
    assert d["complete"] is True and d["frames"] > 0


def test_nothing_recorded_is_written_over(tmp_path, synthetic_log):
    """export onto its own LOG, and record/simulate onto an existing file, refuse and keep the file."""
    log = tmp_path / "trial.mcap"
    log.write_bytes(Path(synthetic_log[0]).read_bytes())
    before = log.read_bytes()
    link = tmp_path / "trial-link.mcap"
    link.symlink_to(log)
    attempts = [
        (["export", str(log), "--csv", str(log)], "--csv"),
        (["export", str(log), "--csv", str(link)], "--csv"),
        (["export", str(synthetic_log[0]), "--csv", str(log)], "--csv"),  # another recording
        (["record", "--port", "/dev/null", "--out", str(log), "--duration", "1"], "--out"),
        (["simulate", "--tissue", "liver-with-tumour", "--position-mm", "30", "15",
          "--duration", "0.1", "--out", str(log)], "--out"),
        (["record", "--port", "/dev/null", "--out", str(tmp_path), "--duration", "1"], "--out"),
        (["record", "--port", "/dev/null", "--out", str(log / "x.mcap"), "--duration", "1"], "--out"),
    ]
    for args, needle in attempts:
        proc = palpate(*args, check=False)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr, proc.stderr
        assert log.read_bytes() == before


def test_export_killed_leaves_no_part_file(tmp_path):
    import signal

    from sim import defaults
    from sim.forward import TissueSimulator
    from sim.phantoms import load_phantom

    info, films = defaults.device()
    sim = TissueSimulator(load_phantom("liver-with-tumour"), info, films=films, seed=0)
    log = tmp_path / "long.mcap"
    with LogWriter(log, info) as w:
        for k in range(60):  # 60 s at 1 kHz: far more than an export finishes in the wait below
            n = 1000
            frames = k * n + np.arange(n)
            w.write_block(FrameBlock(info, sim.generate(n), frames.astype(np.uint32),
                                     (frames * 1000).astype(np.uint64), frames / 1000.0))
    out = tmp_path / "long.csv"
    proc = subprocess.Popen([sys.executable, "-m", "app", "export", str(log), "--csv", str(out), "--per", "frame"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def parts():
        return [p for p in tmp_path.iterdir() if ".part" in p.name]

    deadline = time.monotonic() + 60
    while not parts() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert parts() or proc.poll() is not None  # the export writes through a temporary file
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode in (0, 130), err
    assert not parts()
    assert out.exists() == (proc.returncode == 0)


def test_record_warns_when_the_sensor_is_not_the_device_file(tmp_path):
    link = tmp_path / "sensor"
    out = tmp_path / "small.mcap"
    with Emulator(str(link), SyntheticGenerator(default_info(4, 4, 500.0))):
        proc = palpate("record", "--port", str(link), "--out", str(out), "--duration", "0.3")
    warning = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert len(warning) == 1, proc.stderr
    assert "16x8 at 1000 Hz" in warning[0] and "4x4 at 500 Hz" in warning[0] and "--device-file" in warning[0]
    assert json.loads(palpate("info", str(out), "--json").stdout)["frames"] > 0  # recorded all the same
