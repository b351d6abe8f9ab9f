"""Tool poses through the real command line: recorded from senders written apart, read back on the
frames' clock, given to each reading by ``analyze --json``, exported, and the jaw angle as the jaw gap."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from devices.log import open_recording
from tests.igtl.pose_senders import JsonLinesWriter, TransformServer
from tests.lsl.conftest import palpate

SIM = "sim:liver-with-tumour"


def poses_in_file(path) -> list[dict]:
    """The /palpate/poses messages read with the mcap library alone (no Palpate code)."""
    with open(path, "rb") as f:
        return [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages()
                if ch.topic == "/palpate/poses"]


def frame_clock(rec) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, host_time_s) of every frame of the log."""
    ts, hs = [], []
    for block, t_s in rec.blocks():
        ts.append(t_s)
        hs.append(block.host_time_s)
    return np.concatenate(ts), np.concatenate(hs)


def assert_on_the_frames_clock(rec, recorded: list[dict]) -> None:
    """Each pose sits on the frames' timeline where its arrival puts it: after every frame that had
    arrived before it (those were captured before it arrived), and no later than the newest of those
    plus the time between their arrivals and a quarter of a second of lateness (a loaded machine).
    A pose placed by another clock (the wall clock, the sender's) is off by far more."""
    t, h = frame_clock(rec)
    checked = 0
    for p in recorded:
        j = int(np.searchsorted(h, p["host_time_s"], side="right")) - 1
        if j < 0 or p["host_time_s"] > h[-1]:
            continue
        assert t[: j + 1].max() <= p["time_s"] + 0.002, (p, t[j])
        assert p["time_s"] <= t[j] + (p["host_time_s"] - h[j]) + 0.25, (p, t[j])
        checked += 1
    assert checked > len(recorded) // 2


@pytest.fixture(scope="module")
def igtl_log(tmp_path_factory):
    """5 s of a simulated grasp recorded with poses from a TRANSFORM server written apart, which
    pauses 1.5 s after its 30th pose."""
    tmp = tmp_path_factory.mktemp("pose")
    server = TransformServer(count=80, period_s=0.05, pause_after=30, pause_s=1.5)
    log = tmp / "igtl.mcap"
    try:
        proc = palpate("record", "--source", SIM, "--duration", "5", "--out", str(log),
                       "--pose", f"igtl:127.0.0.1:{server.port}/ToolToReference", timeout=120)
    finally:
        server.close()
    return log, server.sent.items, proc


def test_poses_from_an_igtl_server_read_back_as_sent_on_the_frames_clock(igtl_log):
    log, sent, proc = igtl_log
    recorded = poses_in_file(log)
    assert len(recorded) >= 50, proc.stderr
    by_k = {k: (at, m) for at, k, m, _j in sent}
    for p in recorded:  # each equal to one sent, in order, bit for bit (float32 on the wire)
        k = round((p["matrix"][0][3] - 10.0) / 0.5)
        at, m = by_k[k]
        np.testing.assert_array_equal(np.array(p["matrix"]), m)
        assert p["name"] == "ToolToReference" and p["sender_time_s"] == pytest.approx(1.0e9 + k, abs=1e-6)
        assert at <= p["host_time_s"] < at + 0.5  # stamped on arrival, time.monotonic(), as frames are
    arrived = sorted(recorded, key=lambda p: p["host_time_s"])  # TCP keeps the order sent
    ks = [round((p["matrix"][0][3] - 10.0) / 0.5) for p in arrived]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    with open_recording(log) as rec:
        assert_on_the_frames_clock(rec, recorded)
        assert len(rec.poses) == len(recorded)
        silences = [e for e in rec.events if e.kind == "pose_source" and e.data["state"] == "silent"]
        assert silences and "silent" in silences[0].text  # the pause is said, not a stale pose
    # the three bad ones (not a rotation, NaN, a bad CRC) were counted and skipped, in one line each
    assert "3 skipped" in proc.stdout, proc.stdout
    assert "not orthonormal" in proc.stderr and "not finite" in proc.stderr and "CRC" in proc.stderr
    assert "silent" in proc.stderr and "poses again" in proc.stderr
    info = json.loads(palpate("info", str(log), "--json").stdout)["poses"]
    assert info["count"] == len(recorded) and info["names"] == ["ToolToReference"]
    assert info["sources"] == [f"igtl:127.0.0.1:{proc.args[proc.args.index('--pose') + 1].split(':')[2]}"]
    assert info["silences"] >= 1
    assert "tool poses (ToolToReference)" in palpate("info", str(log)).stdout


def test_analyze_gives_each_reading_the_nearest_pose_within_the_tolerance(igtl_log):
    log, _sent, _proc = igtl_log
    doc = json.loads(palpate("analyze", str(log), "--json").stdout)
    section = doc["poses"]
    recorded = poses_in_file(log)
    times = np.array([p["time_s"] for p in recorded])
    assert section["tolerance_s"] == 0.1 and section["match"] == "nearest"
    readings = section["readings"]
    assert len(readings) > 20
    nulls = 0
    for r in readings:
        j = int(np.argmin(np.abs(times - r["t_s"])))  # brute force, apart from Palpate's search
        if abs(times[j] - r["t_s"]) <= 0.1:
            # two poses read from the socket at once (a loaded machine) share their arrival time: either
            tied = [recorded[k]["matrix"] for k in np.flatnonzero(times == times[j])]
            assert r["pose"] is not None and r["pose"]["matrix"] in tied, r
            assert r["pose"]["dt_s"] == pytest.approx(times[j] - r["t_s"], abs=1e-9)
        else:
            assert r["pose"] is None, r
            nulls += 1
    assert nulls > 0 and section["readings_with_pose"] == len(readings) - nulls  # the 1.5 s pause
    assert all("pose" in a for a in doc["alerts"])
    assert "pose" in doc["force"]["at_max_grasp"]


def test_export_carries_the_poses_as_csv_and_ros2_pose_stamped(igtl_log, tmp_path):
    log, _sent, _proc = igtl_log
    recorded = poses_in_file(log)
    out = tmp_path / "poses.csv"
    palpate("export", str(log), "--csv", str(out), "--per", "pose")
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(recorded)
    for row, p in zip(rows, recorded, strict=True):
        m = np.array(p["matrix"])
        assert [float(row[f"m{r}{c}"]) for r in range(3) for c in range(4)] == m[:3].ravel().tolist()
        assert float(row["t_s"]) == pytest.approx(p["time_s"], abs=1e-6)
    bag = tmp_path / "bag"
    palpate("export", str(log), "--ros2", str(bag))
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/palpate/tool_pose"]
        assert conns and conns[0].msgtype == "geometry_msgs/msg/PoseStamped"
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    assert len(msgs) == len(recorded)
    for msg, p in zip(msgs, recorded, strict=True):
        m = np.array(p["matrix"])
        assert msg.header.frame_id == "Reference"
        pos = msg.pose.position
        np.testing.assert_allclose([pos.x, pos.y, pos.z], m[:3, 3] / 1000.0, rtol=0, atol=1e-12)
        q = msg.pose.orientation  # the rotation back from the quaternion, written here
        x, y, z, w = q.x, q.y, q.z, q.w
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(r, m[:3, :3], atol=1e-6)


def test_json_lines_poses_and_the_jaw_angle_as_the_jaw_gap(tmp_path):
    hinged = tmp_path / "hinged.toml"
    from feedback.device_config import DEFAULT_DEVICE

    text = open(DEFAULT_DEVICE).read()
    hinged.write_text(text.replace("[jaw]\n", "[jaw]\nhinge_mm = 20.0\n", 1))
    fifo = tmp_path / "poses.fifo"

    def jaw(k: int) -> float:
        return 5.0 if k < 30 else 10.0

    writer = JsonLinesWriter(fifo, count=60, period_s=0.05, jaw_deg=jaw)
    log = tmp_path / "jsonl.mcap"
    proc = palpate("record", "--source", SIM, "--device-file", str(hinged), "--duration", "6",
                   "--out", str(log), "--pose", f"jsonl:{fifo}", "--jaw-from-pose", timeout=120)
    writer.thread.join(10)
    recorded = poses_in_file(log)
    assert len(recorded) >= 50, proc.stderr
    by_k = {k: (m, j) for _at, k, m, j in writer.sent.items}
    for p in recorded:
        k = round((p["matrix"][0][3] - 10.0) / 0.5)
        np.testing.assert_allclose(np.array(p["matrix"]), by_k[k][0], atol=1e-12)
        assert p["jaw_angle_deg"] == by_k[k][1] and p["sender_time_s"] == 1000.0 + k
    assert "4 skipped" in proc.stdout, proc.stdout  # not JSON, not a rotation, NaN, neither pose nor angle
    with open_recording(log) as rec:
        assert_on_the_frames_clock(rec, recorded)
        t, _h = frame_clock(rec)
        gaps = np.concatenate([b.jaw_gap_mm for b, _t in rec.blocks()])
        events = {e.data.get("key"): e.data.get("value") for e in rec.events if e.kind == "setting"}
    assert events["jaw_gap_from"] == f"the jaw angle of jsonl:{fifo}"
    # gap = hinge x tan(angle): 20 tan 5 deg = 1.750 mm, then 20 tan 10 deg = 3.527 mm, per frame
    five, ten = 20.0 * math.tan(math.radians(5.0)), 20.0 * math.tan(math.radians(10.0))
    step = next(p["time_s"] for p in recorded if p["jaw_angle_deg"] == 10.0)
    first = recorded[0]["time_s"]
    before = gaps[(t > first + 0.05) & (t < step - 0.05)]
    after = gaps[(t > step + 0.05) & (t < recorded[-1]["time_s"])]
    assert before.size > 100 and after.size > 100
    np.testing.assert_allclose(before, five, atol=0.0015)  # micrometres in the log
    np.testing.assert_allclose(after, ten, atol=0.0015)
    # after the writer stops, a second on: no stale angle, no gap
    late = gaps[t > recorded[-1]["time_s"] + 1.2]
    assert late.size > 50 and np.isnan(late).all()
    thickness = json.loads(palpate("analyze", str(log), "--json").stdout)["thickness"]
    assert thickness is not None and thickness["measured"]


def test_bad_pose_sources_are_one_line(tmp_path):
    import socket

    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    holder.close()
    log = tmp_path / "absent.mcap"
    proc = palpate("record", "--source", SIM, "--duration", "2", "--out", str(log),
                   "--pose", f"igtl:127.0.0.1:{port}")
    assert f"OpenIGTLink pose server 127.0.0.1:{port}" in proc.stderr  # said, and the frames recorded
    assert "0 tool poses" in proc.stdout and "not connected" in proc.stderr
    assert json.loads(palpate("info", str(log), "--json").stdout)["poses"]["count"] == 0
    for args, says in ((["--pose", f"jsonl:{tmp_path / 'nothing'}"], "No such file"),
                       (["--pose", "tracker:1"], "expected one of"),
                       (["--pose", "igtl:localhost:notaport"], "port 1..65535"),
                       (["--jaw-from-pose"], "needs a pose source"),
                       (["--pose", f"igtl:127.0.0.1:{port}", "--jaw-from-pose"], "hinge_mm")):
        bad = palpate("record", "--source", SIM, "--duration", "1", "--out", str(tmp_path / "x.mcap"),
                      *args, check=False)
        lines = bad.stderr.strip().splitlines()
        assert bad.returncode == 2 and len(lines) == 1 and says in lines[0], bad.stderr
        assert "Traceback" not in bad.stderr
    plain = tmp_path / "plain.mcap"
    palpate("record", "--source", SIM, "--duration", "1", "--out", str(plain))
    assert json.loads(palpate("info", str(plain), "--json").stdout)["poses"] is None
    assert json.loads(palpate("analyze", str(plain), "--json").stdout)["poses"] is None


def test_lsl_pose_stream_recorded_as_sent(tmp_path):
    """An LSL outlet written here with plain pylsl (on loopback, .ci/lsl-loopback.cfg): position,
    quaternion and jaw angle per sample."""
    import threading
    import time

    import pylsl

    name = f"palpate-test-pose-{tmp_path.name}"
    info = pylsl.StreamInfo(name, "Pose", 8, 40.0, pylsl.cf_double64, f"{name}-id")
    outlet = pylsl.StreamOutlet(info)
    sent: list[tuple[float, list[float]]] = []
    stop = threading.Event()

    def push() -> None:
        k = 0
        while not stop.is_set() and k < 400:
            if outlet.have_consumers():
                a = 0.05 * k
                values = [10.0 + 0.5 * k, -20.25, 35.5, 0.0, 0.0, math.sin(a / 2), math.cos(a / 2), 2.0 + 0.1 * k]
                stamp = pylsl.local_clock()
                outlet.push_sample(values, stamp)
                sent.append((stamp, values))
                k += 1
            time.sleep(0.025)

    pusher = threading.Thread(target=push, daemon=True)
    pusher.start()
    log = tmp_path / "lsl.mcap"
    try:
        proc = palpate("record", "--source", SIM, "--duration", "5", "--out", str(log), "--pose", f"lsl:{name}",
                       timeout=120)
    finally:
        stop.set()
        pusher.join(5)
    recorded = poses_in_file(log)
    assert len(recorded) >= 40, proc.stderr
    by_x = {v[0]: (stamp, v) for stamp, v in sent}
    for p in recorded:
        stamp, v = by_x[p["matrix"][0][3]]
        expected = JsonLinesWriter.expected(round((v[0] - 10.0) / 0.5))
        np.testing.assert_allclose(np.array(p["matrix"]), expected, atol=1e-12)
        assert p["jaw_angle_deg"] == v[7] and p["name"] == name
        assert abs(p["sender_time_s"] - stamp) < 0.01  # its LSL stamp, on this host's LSL clock
    with open_recording(log) as rec:
        assert_on_the_frames_clock(rec, recorded)
