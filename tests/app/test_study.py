"""``palpate study`` as a user runs it: simulated logs whose answers are known, alone, on a local
Dask cluster and on a real scheduler with two workers started separately, and the HTML report."""

from __future__ import annotations

import base64
import importlib.util
import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.log import LogWriter, open_recording

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def palpate(*args, env=None, timeout=180):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


def study_json(*args, expect=0):
    proc = palpate("study", *args, "--json")
    assert proc.returncode == expect, proc.stderr
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Four 2 s logs: liver beside the tumour at 6 N, over it at 14 N (above the 12 N limit),
    uniform rubber sample 1 (112 kPa), and the first log again with 30 frames cut out."""
    d = tmp_path_factory.mktemp("study")
    env = {"PALPATE_LIBRARY": str(d / "lib.sqlite")}
    runs = [("beside", "liver-with-tumour", "17", "12", "6", "1.5"),
            ("over", "liver-with-tumour", "20", "12", "14", "1.5"),
            ("rubber", "rubber-sample-1", "30", "15", "6", "1.5")]
    paths = {}
    for k, (name, tissue, x, y, force, vib) in enumerate(runs):
        out = d / f"{name}.mcap"
        proc = palpate("simulate", "--tissue", tissue, "--position-mm", x, y, "--duration", "2",
                       "--force-n", force, "--vibration-n", vib, "--seed", str(k), "--out", str(out),
                       env=env)
        assert proc.returncode == 0, proc.stderr
        paths[name] = str(out)
    gap = d / "gap.mcap"
    with open_recording(paths["beside"]) as rec:
        block = rec.read()
        attachments = {n: (a.media_type, a.data) for n, a in rec.attachments.items()}
    keep = np.r_[0:500, 530:len(block)]
    from devices.types import FrameBlock
    cut = FrameBlock(block.info, block.counts[keep], block.seq[keep], block.device_time_us[keep],
                     block.host_time_s[keep])
    with LogWriter(gap, block.info, source="test gap", attachments=attachments) as w:
        for a in range(0, len(cut), 100):
            w.write_block(cut.slice(a, min(a + 100, len(cut))))
    paths["gap"] = str(gap)
    return paths


@pytest.fixture(scope="module")
def serial(logs):
    order = [logs[k] for k in ("beside", "over", "rubber", "gap")]
    return order, study_json(*order)


def _hop_force_n(target_n: float, hop_s: float) -> np.ndarray:
    """The simulated jaw force of a 2 s log (simulate's default cycle), mean per hop of 1 kHz frames."""
    from sim.grasp import GraspProfile

    hop = int(round(hop_s * 1000))
    t = np.arange(2000) / 1000.0
    return GraspProfile(target_force_n=target_n, vibration_n=1.5).force_n(t).reshape(-1, hop).mean(axis=1)


def test_per_session_numbers_match_what_is_known(logs, serial):
    order, result = serial
    s = {Path(x["path"]).stem: x for x in result["sessions"]}
    assert [x["path"] for x in result["sessions"]] == order
    for name in ("beside", "over", "rubber", "gap"):
        assert s[name]["ok"] and s[name]["error"] is None
        # the same pipeline run as `palpate analyze`
        analyzed = json.loads(palpate("analyze", logs[name], "--json").stdout)
        assert s[name]["max_grasp_force_n"] == analyzed["frame_stats"]["max_grasp_force_n"]
        assert s[name]["maps"] == analyzed["maps"]
    assert s["beside"]["duration_s"] == pytest.approx(2.0) and s["beside"]["frames"] == 2000
    assert s["gap"]["lost_frames"] == 30 and s["gap"]["frames"] == 1970 and not s["gap"]["intact"]
    assert s["beside"]["lost_frames"] == 0 and s["beside"]["intact"]
    # the simulator's own jaw force, averaged per pipeline hop, is the truth the pipeline recovers
    for name, force_n in (("beside", 6.0), ("over", 14.0)):
        truth = _hop_force_n(force_n, s[name]["hop_s"])
        p = s[name]["grasp_force_percentiles_n"]
        for q in (50, 90, 95, 99):
            assert p[f"p{q}"] == pytest.approx(np.percentile(truth, q), abs=0.1), (name, q)
        assert s[name]["max_grasp_force_n"] == pytest.approx(truth.max(), abs=0.1)
    assert s["beside"]["time_above_overforce_s"] == 0.0
    # 14 N (12.5..15.5 with the vibration) from the close ramp's 12 N crossing to the end
    crossing_s = 0.2 + 0.3 * math.acos(1 - 2 * 12 / 14) / math.pi
    assert s["over"]["time_above_overforce_s"] == pytest.approx(2.0 - crossing_s, abs=0.06)
    assert s["over"]["alerts_by_kind"].get("overforce", 0) >= 1
    assert "overforce" not in s["beside"]["alerts_by_kind"]
    # the tumour (60 kPa in 6 kPa, r 2.5 mm, centre (20, 12) mm) under rows 9-12 when the jaw is at (17, 12):
    # the 1 mm face reads its own modulus all over its inside, so the stiffest taxel is one of those
    spot = s["beside"]["stiffest_spot"]
    x, y = 17 + (spot["row"] - 7.5), 12 + (spot["col"] - 3.5)
    assert math.hypot(x - 20, y - 12) <= 2.0 and spot["class"] == "firm", spot
    assert spot["modulus_kpa"] == pytest.approx(60.0, rel=0.2)
    assert spot["contrast"] == pytest.approx(10.0, rel=0.25)
    assert s["beside"]["median_modulus_kpa_by_class"]["very soft"] == pytest.approx(6.0, rel=0.2)
    assert s["beside"]["alerts_by_kind"].get("stiff_spot", 0) >= 1
    assert "stiff_spot" not in s["rubber"]["alerts_by_kind"]  # uniform tissue: no spot, however hard
    # uniform rubber: every taxel hard, nothing stands out
    rub = s["rubber"]
    assert rub["taxels_by_class"] == {"hard": 128}
    assert rub["median_modulus_kpa_by_class"]["hard"] == pytest.approx(112.15, rel=0.15)
    assert rub["stiffest_spot"]["contrast"] == pytest.approx(1.0, abs=0.2)
    agg = result["aggregate"]
    assert (agg["sessions"], agg["failed"]) == (4, 0)
    assert agg["frames"] == 2000 * 3 + 1970 and agg["lost_frames"] == 30
    assert agg["max_grasp_force_n"] == s["over"]["max_grasp_force_n"]
    assert agg["max_grasp_force_path"] == logs["over"]
    assert agg["time_above_overforce_s"] == pytest.approx(s["over"]["time_above_overforce_s"])
    assert agg["stiffest_spot"]["path"] == logs["rubber"]  # 112 kPa beats the 60 kPa tumour
    assert "plot_data" not in json.dumps(result)


def test_a_failing_log_is_reported_with_its_error(logs, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 100)
    missing = tmp_path / "gone.mcap"
    result = study_json(logs["beside"], str(junk), str(missing), expect=1)
    ok, bad, gone = result["sessions"]
    assert ok["ok"] and not bad["ok"] and not gone["ok"]
    assert "junk.mcap" in bad["error"] and "gone.mcap" in gone["error"]
    assert result["aggregate"]["failed"] == 2 and result["aggregate"]["sessions"] == 3
    text = palpate("study", logs["beside"], str(junk))
    assert text.returncode == 1 and "FAILED" in text.stdout and "Traceback" not in text.stderr


def test_two_local_workers_give_the_same_answer_to_the_last_digit(serial):
    order, expected = serial
    proc = palpate("study", *order, "--workers", "2", "--json")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr  # no warnings from the cluster
    assert json.loads(proc.stdout) == expected


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_real_scheduler_with_two_separate_workers_gives_the_same_answer(serial, tmp_path):
    order, expected = serial
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(BIN / "dask")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=open(tmp_path / "scheduler.log", "w"), cwd=tmp_path)]
    try:
        for k in range(2):
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                 "--name", f"w{k}"], stdout=subprocess.DEVNULL,
                stderr=open(tmp_path / f"worker{k}.log", "w"), cwd=tmp_path))
        from distributed import Client

        deadline = time.monotonic() + 60
        while True:  # both workers registered with the scheduler
            try:
                with Client(address, timeout="5s") as client:
                    client.wait_for_workers(2, timeout=max(deadline - time.monotonic(), 1))
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        result = study_json(*order, "--scheduler", address)
        assert result["sessions"] == expected["sessions"]
        assert result["aggregate"] == expected["aggregate"]
        assert all(p.poll() is None for p in procs)  # the cluster ran the study and is still up
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_the_report_embeds_plots_and_names_every_log(logs, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_text("nope")
    report = tmp_path / "study.html"
    proc = palpate("study", logs["beside"], logs["over"], str(junk), "--report", str(report))
    assert proc.returncode == 1 and report.is_file() and "report" in proc.stderr
    text = report.read_text()
    pngs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(pngs) == 3  # the study's distributions and one per analysed session
    for data in pngs:
        assert base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n"
    for path in (logs["beside"], logs["over"], str(junk)):
        assert path in text
    assert "not an MCAP recording" in text and "<script" not in text
    assert not list(tmp_path.glob("*.part"))


def test_one_calibration_for_every_log(logs, tmp_path):
    """Re-analysis with a calibration of twice the curve's s: the same ratios read half the modulus."""
    import tomllib

    import tomli_w

    from feedback.calibration import default_calibration_path

    doc = tomllib.loads(default_calibration_path().read_text())
    doc["curve"]["s_per_kpa"] *= 2
    doc["range"]["modulus_kpa"] = [v / 2 for v in doc["range"]["modulus_kpa"]]
    text = tomli_w.dumps(doc)
    cal = tmp_path / "steeper.toml"
    cal.write_text(text)
    base = study_json(logs["rubber"])["sessions"][0]
    redo = study_json(logs["rubber"], "--calibration", str(cal))["sessions"][0]
    assert base["calibration"] == "embedded" and redo["calibration"] == "steeper.toml"
    assert redo["stiffest_spot"]["modulus_kpa"] == pytest.approx(
        base["stiffest_spot"]["modulus_kpa"] / 2, rel=0.02)
    bad = tmp_path / "bad.toml"
    bad.write_text("format = 'nope'\n")
    proc = palpate("study", logs["rubber"], "--calibration", str(bad))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_studying_a_trial_from_the_library(logs, tmp_path):
    env = {"PALPATE_LIBRARY": str(tmp_path / "lib.sqlite")}
    assert palpate("library", "add", logs["beside"], logs["rubber"], "--trial", "T1",
                   env=env).returncode == 0
    proc = palpate("study", "--trial", "T1", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    assert [s["path"] for s in json.loads(proc.stdout)["sessions"]] == [logs["beside"], logs["rubber"]]


@pytest.mark.parametrize("args, needle", [
    (["--workers", "0"], "--workers"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    (["--report", "REPORT_DIR/none/x.html"], "--report"),
    (["--report", "REPORT_DIR/x.txt"], "--report"),
    (["--report", "LOG"], "--report"),
    (["--dashboard", "127.0.0.1:0"], "--dashboard"),
    pytest.param(["--workers", "2", "--dashboard", "127.0.0.1:0"], "bokeh",
                 marks=pytest.mark.skipif(importlib.util.find_spec("bokeh") is not None,
                                          reason="bokeh is installed: the dashboard can run")),
    (["--trial", "no-such-trial"], "no-such-trial"),
])
def test_usage_errors_are_one_line(logs, tmp_path, args, needle):
    args = [a.replace("REPORT_DIR", str(tmp_path)).replace("LOG", logs["gap"]) for a in args]
    proc = palpate("study", logs["beside"], *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert Path(logs["gap"]).read_bytes()[:5] == b"\x89MCAP"


def test_progress_bar_on_a_terminal(logs):
    import pty

    leader, follower = pty.openpty()
    try:
        proc = subprocess.run([sys.executable, "-m", "app", "study", logs["beside"], logs["over"]],
                              stdout=subprocess.PIPE, stderr=follower, cwd=ROOT, timeout=120)
        os.close(follower)
        follower = None
        out = b""
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
    finally:
        if follower is not None:
            os.close(follower)
        os.close(leader)
    assert proc.returncode == 0
    assert b"study of 2 log(s) [" in out and b"100.0%" in out


def test_a_long_force_series_is_drawn_from_an_envelope_that_keeps_every_peak():
    from app.study.plots import envelope

    t = np.arange(144_000) * 0.025  # an hour of windows
    f = np.sin(t) * 5 + 6
    f[77_777] = 30.0  # one overforce spike
    f[100] = np.nan
    te, fe = envelope(t, f, points=2000)
    assert len(te) <= 2000 and np.all(np.diff(te) > 0)
    assert 30.0 in fe and np.nanmax(fe) == 30.0 and np.nanmin(fe) == pytest.approx(1.0, abs=1e-3)
    short_t, short_f = envelope(t[:50], f[:50])
    assert np.array_equal(short_t, t[:50]) and np.array_equal(short_f, f[:50], equal_nan=True)


def _children(pid: int) -> set[int]:
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(entry.name))
    return out


def test_a_kill_stops_the_local_cluster_without_leaving_workers(logs):
    proc = subprocess.Popen([sys.executable, "-m", "app", "study", *([logs["over"]] * 6),
                             "--workers", "2"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    workers: set[int] = set()
    deadline = time.monotonic() + 60
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        workers |= _children(proc.pid)
        time.sleep(0.1)
    assert len(workers) >= 2, "the local cluster's worker processes never started"
    proc.terminate()
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.strip().splitlines() == ["palpate study: interrupted"], err
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() for p in workers):
        time.sleep(0.2)
    assert not [p for p in workers if Path(f"/proc/{p}").exists()]
