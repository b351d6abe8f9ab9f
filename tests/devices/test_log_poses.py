"""Tool poses in a log, written and read back without a session: their place on the frames' timeline
against arithmetic done here, their values, a jaw angle alone, a log without them."""

from __future__ import annotations

import math

import numpy as np
from mcap.reader import make_reader

from devices.emulator import default_info
from devices.log import LogWriter, open_recording
from devices.poses import PoseSample
from devices.types import FrameBlock

INFO = default_info()
RATE = INFO.sample_rate_hz
H0 = 5000.0  # the first frame's capture on the host's monotonic clock


def block(i: int, delay_s: float, n: int = 10) -> FrameBlock:
    """Block i: frames i*n .. i*n+n-1, captured 1/RATE apart from H0, all arriving delay_s after the last."""
    k = np.arange(i * n, i * n + n)
    arrival = H0 + k[-1] / RATE + delay_s
    counts = np.zeros((n, INFO.rows, INFO.cols, INFO.films), np.int16)
    return FrameBlock(INFO, counts, k.astype(np.uint32), (k * 1e6 / RATE).astype(np.uint64),
                      np.full(n, arrival))


def turned(a: float, x: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = (x, 2.0, -3.5)
    return m


def test_poses_sit_on_the_timeline_by_the_least_delayed_frame_and_read_back_exactly(tmp_path):
    path = tmp_path / "poses.mcap"
    # each block's lateness, varying as a loaded machine's does (the blocks still arrive in order)
    delays = [0.004, 0.012, 0.003, 0.011, 0.002, 0.010, 0.009, 0.002, 0.008, 0.004]
    early = PoseSample(H0 - 0.5, "ToolToReference", turned(0.1, 1.0))  # before the first frame
    poses = []
    with LogWriter(path, INFO, fsync=False) as w:
        w.write_poses([early], "igtl:test")
        for i, d in enumerate(delays):
            w.write_block(block(i, d))
            # a pose arriving 3 ms after this block: on the timeline at its arrival minus the least
            # delay so far (a frame arrives late, never early), whatever this block's own delay
            arrival = H0 + (10 * i + 9) / RATE + d + 0.003
            p = PoseSample(arrival, "ToolToReference", turned(0.2 * i, 10.0 + i), 1.7e9 + i,
                           jaw_angle_deg=5.0 + i)
            w.write_poses([p], "igtl:test")
            poses.append((p, arrival - H0 - min(delays[: i + 1])))
        w.write_poses([PoseSample(H0 + 0.2, "JawAngle", None, math.nan, 12.5)], "igtl:test")
    with open_recording(path) as rec:
        track = rec.poses
        assert rec.pose_channels == {"igtl:test": len(poses) + 2}
    by_name = sorted((r for r in track.records if r.name == "ToolToReference"), key=lambda r: r.host_time_s)
    assert by_name[0].time_s == np.float64(-0.5 - delays[0])  # placed from the first frame's delay
    np.testing.assert_array_equal(by_name[0].matrix, early.matrix)
    for (p, expected_s), r in zip(poses, by_name[1:], strict=True):
        assert abs(r.time_s - expected_s) < 1e-6, (r.time_s, expected_s)
        np.testing.assert_array_equal(r.matrix, p.matrix)  # exact: JSON keeps every float64
        assert r.host_time_s == p.host_time_s and r.jaw_angle_deg == p.jaw_angle_deg
        assert r.sender_time_s == p.sender_time_s and r.source == "igtl:test"
    jaw_only = [r for r in track.records if r.matrix is None]
    assert len(jaw_only) == 1 and jaw_only[0].jaw_angle_deg == 12.5
    assert track.nearest(poses[3][1] + 0.0005, 0.1)[0].matrix.tolist() == poses[3][0].matrix.tolist()
    assert track.nearest(100.0, 0.1) is None
    with open(path, "rb") as f:  # any MCAP reader: JSON on its own channel
        topics = {ch.topic: ch.message_encoding for _s, ch, _m in make_reader(f).iter_messages()}
    assert topics["/palpate/poses"] == "json"


def test_a_log_without_poses_has_no_pose_channel_and_reads_as_none(tmp_path):
    path = tmp_path / "plain.mcap"
    with LogWriter(path, INFO, fsync=False) as w:
        w.write_block(block(0, 0.001))
    with open_recording(path) as rec:
        assert len(rec.poses) == 0 and rec.pose_channels == {}
        assert rec.poses.nearest(0.0, 1.0) is None


def test_a_torn_log_keeps_its_flushed_poses_and_repair_carries_them(tmp_path):
    from devices.log.repair import repair_log

    path, fixed = tmp_path / "torn.mcap", tmp_path / "fixed.mcap"
    w = LogWriter(path, INFO, fsync=False)
    for i in range(20):
        w.write_block(block(i, 0.002))
        w.write_poses([PoseSample(H0 + (10 * i + 9) / RATE + 0.004, "ToolToReference", turned(0.1 * i, i))],
                      "jsonl:test")
        w.flush()
    w.abort()  # a crash: no summary, no footer
    with open_recording(path) as rec:
        assert not rec.complete and len(rec.poses) == 20  # read by the recovery scan
        repair_log(rec, fixed)
    with open_recording(fixed) as rec:
        assert rec.complete and len(rec.poses) == 20 and rec.pose_channels == {"jsonl:test": 20}
        np.testing.assert_array_equal(rec.poses.records[7].matrix, turned(0.1 * 7, 7))
