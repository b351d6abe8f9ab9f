"""``palpate export --ros2`` read by rosbags with typed messages and by the mcap package; a bag back
into a log with ``palpate import --format ros2``; bags written apart from Palpate imported."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from devices.log import open_recording
from feedback.device_config import DEFAULT_DEVICE, load_device_config
from tests.lsl.conftest import palpate
from tests.lsl.test_stream import sim_log  # noqa: F401 - the fixture: 3 s of synthetic tissue, a marker
from tests.map_checks import assert_medians_are_analyze

STORE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def grasp_log(tmp_path_factory):
    """2 s of the simulator grasping liver with a tumour: jaw gaps, source states, a per-unit device id."""
    path = tmp_path_factory.mktemp("ros2") / "grasp.mcap"
    palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "30", "15", "--duration", "2",
            "--out", str(path))
    return path


def _typed(bag) -> dict:
    """Every message of the bag, deserialised by rosbags: {topic: [(bag time ns, message), ...]}."""
    out: dict = {}
    with Reader(bag) as reader:
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((t, STORE.deserialize_cdr(raw, c.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert "storage_identifier: mcap" in (bag / "metadata.yaml").read_text()
    return out, types


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_export_ros2_is_typed_messages_equal_to_the_log(grasp_log, tmp_path):
    bag = tmp_path / "grasp-bag"
    out = palpate("export", str(grasp_log), "--ros2", str(bag)).stdout
    assert f"to {bag}" in out
    analysis = json.loads(palpate("analyze", str(grasp_log), "--json").stdout)
    msgs, types = _typed(bag)
    assert types == {"/palpate/frames": "sensor_msgs/msg/Image", "/palpate/map": "sensor_msgs/msg/Image",
                     "/palpate/force": "geometry_msgs/msg/WrenchStamped", "/palpate/events": "std_msgs/msg/String",
                     "/palpate/jaw": "sensor_msgs/msg/JointState",
                     "/palpate/device": "std_msgs/msg/String", "/palpate/calibration": "std_msgs/msg/String",
                     "/palpate/device_info": "std_msgs/msg/String"}
    with open_recording(grasp_log) as rec:
        block = rec.read()
        t_s = np.concatenate([t for _, t in rec.blocks()])
        first_ns = rec.first_ns
        device_toml = bytes(rec.attachments["device_file"].data).decode()
        info = rec.info
    # frames: the log's counts bit for bit, stamped on the log's clock (its first frame's wall time + t_s)
    frames = msgs["/palpate/frames"]
    assert len(frames) == len(block)
    for k in (0, 1, len(frames) // 2, len(frames) - 1):
        t, img = frames[k]
        assert (img.encoding, img.height, img.width, img.is_bigendian) == ("16SC2", 16, 8, 0)
        assert img.step == 8 * 2 * 2 and img.header.frame_id == "palpate_jaw"
        counts = np.frombuffer(img.data.tobytes(), "<i2").reshape(16, 8, 2)
        np.testing.assert_array_equal(counts, block.counts[k])
        assert _stamp_ns(img) == t == first_ns + round(t_s[k] * 1e9)
    # maps: one 32FC1 image per window; each taxel's median is analyze's modulus (or its flag)
    maps = msgs["/palpate/map"]
    assert len(maps) == analysis["maps"] == len(msgs["/palpate/force"])
    assert {m.encoding for _, m in maps} == {"32FC1"}
    grids = np.array([np.frombuffer(m.data.tobytes(), "<f4").reshape(m.height, m.width) for _, m in maps])
    assert_medians_are_analyze(grids, analysis)
    # force: WrenchStamped, the grasp force along z, stamped as its map
    force = np.array([w.wrench.force.z for _, w in msgs["/palpate/force"]])
    assert force.max() == pytest.approx(analysis["frame_stats"]["max_grasp_force_n"], rel=1e-9)
    assert all(_stamp_ns(w) == _stamp_ns(m) for (_, w), (_, m) in zip(msgs["/palpate/force"], maps, strict=True))
    # the files and the description of the frames
    assert msgs["/palpate/device"][0][1].data == device_toml
    assert json.loads(msgs["/palpate/device_info"][0][1].data)["device_id"] == info.device_id
    events = [json.loads(m.data) for _, m in msgs["/palpate/events"]]
    assert {e["kind"] for e in events} >= {"state", "simulation"}
    # the jaw gap: a JointState wherever the frames' gap changes, in metres; held, it is each frame's
    jaw = msgs["/palpate/jaw"]
    assert len(jaw) >= 2 and all(list(j.name) == ["jaw_gap"] for _, j in jaw)
    at = np.array([_stamp_ns(j) for _, j in jaw])
    gap_mm = np.array([j.position[0] * 1000.0 for _, j in jaw])
    stamps = first_ns + np.rint(t_s * 1e9).astype(np.int64)
    index = np.searchsorted(at, stamps, "right") - 1
    known = np.isfinite(block.jaw_gap_mm)
    assert known.any() and (index[known] >= 0).all()
    np.testing.assert_allclose(gap_mm[index[known]], block.jaw_gap_mm[known], rtol=0, atol=1e-9)
    assert all("log_time_s" in e for e in events if e["kind"] != "alert")

    # the same file read by the mcap package alone (what ros2 bag's MCAP storage reads): ros2msg
    # schemas, CDR messages, one channel per topic
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    assert schemas["sensor_msgs/msg/Image"] == "ros2msg"
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    by_topic = {c.topic: summary.statistics.channel_message_counts[i] for i, c in summary.channels.items()}
    assert by_topic["/palpate/frames"] == len(block) and by_topic["/palpate/map"] == analysis["maps"]


def test_a_bag_imported_is_the_log_again(grasp_log, sim_log, tmp_path):  # noqa: F811 - the fixture
    for log in (grasp_log, sim_log):
        bag = tmp_path / f"{log.stem}-bag"
        back = tmp_path / f"{log.stem}-back.mcap"
        palpate("export", str(log), "--ros2", str(bag))
        out = palpate("import", str(bag), "--format", "ros2", "--out", str(back)).stdout
        assert "ros2:" in out
        a = json.loads(palpate("analyze", str(log), "--json").stdout)
        b = json.loads(palpate("analyze", str(back), "--json").stdout)
        differ = {k for k in a if k != "path" and a[k] != b[k]}
        assert not differ, {k: (a[k], b[k]) for k in differ}
        with open_recording(log) as r1, open_recording(back) as r2:
            b1, b2 = r1.read(), r2.read()
            np.testing.assert_array_equal(b1.counts, b2.counts)
            np.testing.assert_array_equal(b1.device_time_us - b1.device_time_us[0], b2.device_time_us)
            assert r1.info == r2.info
            marks = [(round(e.time_s, 3), e.text) for e in r1.events if e.kind == "marker"]
            assert marks == [(round(e.time_s, 3), e.text) for e in r2.events if e.kind == "marker"]
    assert [text for _, text in marks] == ["probe on the bump"]  # the synthetic log's marker came back


def _write_bag(path, frames, stamps_ns, encoding="16SC2", topic="/palpate/frames", bag_times_ns=None):
    """A bag written with rosbags alone, as another lab's program would: frames only, no device files;
    each message's header stamp ``stamps_ns``, its time in the bag ``bag_times_ns`` (default the same)."""
    t = STORE.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, "sensor_msgs/msg/Image", typestore=STORE)
        for counts, ns, bag_ns in zip(frames, stamps_ns, bag_times_ns or stamps_ns, strict=True):
            data = np.ascontiguousarray(counts, "<i2").view(np.uint8).reshape(-1)
            img = t["sensor_msgs/msg/Image"](
                header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
                    sec=int(ns // 10**9), nanosec=int(ns % 10**9)), frame_id="jaw"),
                height=counts.shape[0], width=counts.shape[1], encoding=encoding, is_bigendian=0,
                step=counts.shape[1] * counts.shape[2] * 2, data=data)
            w.write(conn, int(bag_ns), STORE.serialize_cdr(img, "sensor_msgs/msg/Image"))


def test_a_bag_written_elsewhere_is_imported_with_the_shipped_device(tmp_path):
    info = load_device_config(DEFAULT_DEVICE).info
    rng = np.random.default_rng(5)
    frames = rng.integers(-2000, 2000, (300, info.rows, info.cols, 2), dtype=np.int16)
    stamps = 1_700_000_000_000_000_000 + np.arange(300, dtype=np.int64) * 1_000_000
    stamps[150:] += 10_000_000  # 10 frames lost on the way
    _write_bag(tmp_path / "other", frames, stamps)
    palpate("import", str(tmp_path / "other"), "--format", "ros2", "--out", str(tmp_path / "other.mcap"))
    with open_recording(tmp_path / "other.mcap") as rec:
        block = rec.read()
        np.testing.assert_array_equal(block.counts, frames)
        assert rec.info == info
        assert block.seq[149] == 149 and block.seq[150] == 160  # the gap in the stamps is a gap in seq
    summary = json.loads(palpate("info", str(tmp_path / "other.mcap"), "--json").stdout)
    assert summary["frames"] == 300 and summary["gap_count"] == 1


def test_bad_bags_and_bad_outputs_are_one_line(sim_log, tmp_path):  # noqa: F811 - the fixture
    info = load_device_config(DEFAULT_DEVICE).info
    frames = np.zeros((3, info.rows, info.cols, 2), np.int16)
    cases = []
    _write_bag(tmp_path / "maps-only", frames, [1, 2, 3], topic="/palpate/map")
    cases.append((tmp_path / "maps-only", "no /palpate/frames messages"))
    _write_bag(tmp_path / "wrong-shape", frames[:, :8], [1, 2, 3])
    cases.append((tmp_path / "wrong-shape", "16SC2 8 x 8"))
    _write_bag(tmp_path / "backwards", frames, [3, 2, 1], bag_times_ns=[1, 2, 3])  # stamps go back
    cases.append((tmp_path / "backwards", "is not later than the one before"))
    (tmp_path / "not-a-bag").mkdir()
    (tmp_path / "not-a-bag" / "metadata.yaml").write_text("::: not yaml [")
    cases.append((tmp_path / "not-a-bag", "cannot be read"))
    for bag, says in cases:
        proc = palpate("import", str(bag), "--format", "ros2", "--out", str(tmp_path / "x.mcap"), check=False)
        assert proc.returncode == 2, proc.stderr
        assert says in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "Traceback" not in proc.stderr and not (tmp_path / "x.mcap").exists()
    exists = palpate("export", str(sim_log), "--ros2", str(tmp_path / "maps-only"), check=False)
    assert exists.returncode == 2 and "already exists" in exists.stderr
    per = palpate("export", str(sim_log), "--ros2", str(tmp_path / "new"), "--per", "frame", check=False)
    assert per.returncode == 2 and "--per applies to --csv only" in per.stderr
    assert not (tmp_path / "new").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]  # nothing half written


PAD = ('schema = "palpate-device-1"\n[device]\nid = "pad"\nrows = 4\ncols = 3\nfilms = 1\npitch_mm = 2.0\n'
       'sample_rate_hz = 100.0\nvolts_per_count = [1e-3]\n[films]\nforce_mv_per_n = 100.0\n'
       '[amplifier]\ncoupling = "dc"\n')


def test_a_force_only_sensor_round_trips_with_forces_for_a_map(tmp_path):
    import tomllib

    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, LogWriter
    from devices.types import FrameBlock
    from feedback.calibration import default_calibration_path
    from feedback.device_config import parse_device_config

    info = parse_device_config(tomllib.loads(PAD), "pad.toml").info
    counts = np.zeros((300, 4, 3, 1), np.int16)
    counts[80:, 1, 1, 0] = 300
    counts[80:, 2, 1, 0] = 100
    n = len(counts)
    block = FrameBlock(info, counts, np.arange(n, dtype=np.uint32), np.arange(n, dtype=np.uint64) * 10_000,
                       5.0 + np.arange(n) * 0.01)
    log = tmp_path / "pad.mcap"
    attachments = {DEVICE_ATTACHMENT: ("application/toml", PAD.encode()),
                   CALIBRATION_ATTACHMENT: ("application/toml", default_calibration_path().read_bytes())}
    with LogWriter(log, info, source="test pad", attachments=attachments) as w:
        w.write_block(block)
    palpate("export", str(log), "--ros2", str(tmp_path / "pad-bag"))
    msgs, _ = _typed(tmp_path / "pad-bag")
    t, img = msgs["/palpate/frames"][100]
    assert (img.encoding, img.height, img.width, img.step) == ("16SC1", 4, 3, 6)
    np.testing.assert_array_equal(np.frombuffer(img.data.tobytes(), "<i2").reshape(4, 3, 1), counts[100])
    _, last = msgs["/palpate/map"][-1]
    force_n = np.frombuffer(last.data.tobytes(), "<f4").reshape(4, 3)
    assert force_n[1, 1] == pytest.approx(3 * force_n[2, 1], rel=1e-3) and force_n[1, 1] > 0  # N per taxel
    palpate("import", str(tmp_path / "pad-bag"), "--format", "ros2", "--out", str(tmp_path / "back.mcap"))
    a = json.loads(palpate("analyze", str(log), "--json").stdout)
    b = json.loads(palpate("analyze", str(tmp_path / "back.mcap"), "--json").stdout)
    assert {k for k in a if k != "path" and a[k] != b[k]} == set()
    assert a["force_only"] is True
