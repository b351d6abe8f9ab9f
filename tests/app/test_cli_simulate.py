"""``palpate simulate`` and ``palpate emulate --tissue`` as a user runs them (subprocess, real files, real pty)."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from devices.log import open_recording


def palpate(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_simulate_writes_a_log_that_reads_back(tmp_path):
    out = tmp_path / "sim.mcap"
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "20", "12",
                   "--duration", "1.5", "--seed", "3", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["frames"] == 1500 and summary["tissue"] == "liver-with-tumour"
    with open_recording(out) as rec:
        assert rec.complete and rec.integrity().intact and rec.frames == 1500
        block = rec.read()
        assert block.counts.shape == (1500, rec.info.rows, rec.info.cols, 2)
        kinds = [e.kind for e in rec.events]
        assert "simulation" in kinds
        sim_event = next(e for e in rec.events if e.kind == "simulation")
        assert sim_event.data["position_mm"] == [20.0, 12.0] and sim_event.data["seed"] == 3
    # the same seed gives the same frames, bit for bit
    again = tmp_path / "again.mcap"
    assert palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "20", "12",
                   "--duration", "1.5", "--seed", "3", "--out", str(again)).returncode == 0
    with open_recording(again) as rec2, open_recording(out) as rec1:
        assert np.array_equal(rec1.read().counts, rec2.read().counts)


def test_simulate_takes_a_phantom_file_in_real_time(tmp_path):
    phantom = tmp_path / "mine.toml"
    phantom.write_text('name = "mine"\nthickness_mm = 3.0\nsize_mm = [40.0, 20.0]\nmodulus_kpa = 20.0\n')
    out = tmp_path / "mine.mcap"
    proc = palpate("simulate", "--tissue", str(phantom), "--position-mm", "20", "10",
                   "--duration", "0.2", "--realtime", "--hold", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "200 frames" in proc.stdout and out.is_file()


@pytest.mark.parametrize("args, needle", [
    (["--tissue", "no-such-tissue", "--position-mm", "1", "1"], "no-such-tissue"),
    (["--tissue", "liver-with-tumour", "--position-mm", "500", "500"], "--position-mm"),
    (["--tissue", "liver-with-tumour", "--position-mm", "1", "x"], "--position-mm"),
    (["--tissue", "liver-with-tumour", "--position-mm", "1", "1", "--duration", "-1"], "--duration"),
    (["--tissue", "BAD", "--position-mm", "1", "1"], "modulus_kpa"),
    (["--tissue", "liver-with-tumour", "--position-mm", "1e308", "1"], "--position-mm"),
    (["--tissue", "liver-with-tumour", "--position-mm", "1", "1", "--force-n", "1e308"], "--force-n"),
    (["--tissue", "liver-with-tumour", "--position-mm", "1", "1", "--seed", "-1"], "--seed"),
])
def test_simulate_user_errors_are_one_line(tmp_path, args, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\nthickness_mm = 3.0\nsize_mm = [40.0, 20.0]\nmodulus_kpa = -2.0\n')
    args = [str(bad) if a == "BAD" else a for a in args]
    proc = palpate("simulate", *args, "--out", str(tmp_path / "x.mcap"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_emulate_streams_the_simulator_over_a_pty(tmp_path):
    from devices.serial_source import SerialSource

    link = tmp_path / "sensor"
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", str(link),
                             "--tissue", "rubber-sample-1", "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 15
        while not link.exists() and time.monotonic() < end:
            time.sleep(0.05)
        assert link.exists(), proc.stderr.read() if proc.poll() is not None else "no link"
        source = SerialSource(str(link))
        source.start()
        frames = []
        # the link comes first and the first frame after the tissue is built and its grasp cycle made
        # (about 2 s on a quiet machine, 10 s at load 10): a booting board, which the source waits for
        end = time.monotonic() + 40
        while sum(len(b) for b in frames) < 600 and time.monotonic() < end:
            block = source.read(timeout=0.2)
            if block is not None:
                frames.append(block)
        source.stop()
        assert frames, f"no frame in 40 s from palpate emulate on {link}"
        counts = np.concatenate([b.counts for b in frames])
        assert counts.shape[0] >= 600
        # a uniform rubber sample: every taxel's total film sees the same signal, far above the noise
        total = counts[..., 1].astype(float)
        assert total.std(axis=0).mean() > 3 * 1.0
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_simulate_then_analyze_finds_the_tumour(tmp_path):
    """What a reviewer does: simulate a grasp on the liver, analyse the log, find the tumour."""
    from sim import defaults
    from sim.phantoms import load_phantom
    from sim.taxel_field import taxel_positions_mm

    out = tmp_path / "liver.mcap"
    position = (20.0, 12.0)
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", *map(str, position),
                   "--duration", "2.5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    proc = palpate("analyze", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    taxels = json.loads(proc.stdout)["taxels"]
    read = [t for t in taxels if t["modulus_kpa"] is not None]
    assert len(read) > 100
    stiffest = max(read, key=lambda t: t["modulus_kpa"])
    x, y = taxel_positions_mm(defaults.device_info_like(None), *position)
    tumour = load_phantom("liver-with-tumour").inclusions[0]
    distance = np.hypot(x[stiffest["row"], stiffest["col"]] - tumour.center_mm[0],
                        y[stiffest["row"], stiffest["col"]] - tumour.center_mm[1])
    assert distance <= tumour.shape.radius_mm
    assert stiffest["modulus_kpa"] == pytest.approx(tumour.modulus_kpa, rel=0.25)
    background = np.median([t["modulus_kpa"] for t in read])
    assert background == pytest.approx(6.0, rel=0.25)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_simulate_stopped_by_a_signal_closes_its_log(tmp_path, sig):
    import signal

    out = tmp_path / "stopped.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "app", "simulate", "--tissue", "liver-with-tumour",
                             "--position-mm", "20", "12", "--duration", "60", "--realtime",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not (out.exists() and out.stat().st_size > 50_000):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no frames written"
            time.sleep(0.05)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and err.strip() == "palpate simulate: interrupted"
    with open_recording(out) as rec:
        assert rec.complete and rec.frames > 0


def test_simulate_injects_sensor_faults_and_writes_their_truth(tmp_path):
    out = tmp_path / "faulty.mcap"
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--duration", "1",
                   "--out", str(out), "--fault", "dead:2,3,total+0.5", "--fault", "gain=1.5:5,1~0.2", "--json")
    assert proc.returncode == 0, proc.stderr
    truth = json.loads(proc.stdout)["sensor_faults"]
    assert [(t["fault"], t["name"], t["films"]) for t in truth] == [("dead", "r2c3", ["total"]),
                                                                  ("gain", "r5c1", ["rigid", "total"])]
    with open_recording(out) as rec:
        events = [e.data for e in rec.events if e.kind == "sensor_fault"]
        counts = rec.read().counts
    assert events == truth
    assert (counts[500:, 2, 3, 1] == 0).all() and (counts[:500, 2, 3, 1] != 0).any()
    bad = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "45", "15", "--out",
                  str(tmp_path / "x.mcap"), "--fault", "dead:16,0")
    assert bad.returncode != 0 and "outside the 16x8 array" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_emulate_announces_each_sensor_fault_it_injects(tmp_path):
    proc = palpate("emulate", "--link", str(tmp_path / "link"), "--duration", "0.3",
                   "--fault", "stuck:1,1,rigid+0.1", "--fault", "bitflip=1@0.1")
    assert proc.returncode == 0, proc.stderr
    assert "sensor fault stuck on r1c1 rigid from 0.1 s" in proc.stdout
