"""ReplaySource: a recording played back as a FrameSource."""

from __future__ import annotations

import time

import numpy as np
import pytest

from devices.errors import InvalidValueError
from devices.log import open_recording
from devices.types import FrameBlock, FrameSource, SourceState
from sim.replay import ReplaySource
from tests.recording_util import synthetic_block, write_log


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """2 s at 1 kHz with a 300 ms hole (300 frames dropped) at 1.0 s."""
    path = tmp_path_factory.mktemp("replay") / "replay.mcap"
    block = synthetic_block(1700, gap_at=1000, gap_frames=300)
    write_log(path, block, chop=50)
    return path, block


def drain(src: ReplaySource, frames: int, timeout_s: float = 10.0) -> tuple[list[FrameBlock], list[float]]:
    blocks, arrivals = [], []
    got = 0
    end = time.monotonic() + timeout_s
    while got < frames and time.monotonic() < end:
        b = src.read(0.05)
        if b is not None:
            blocks.append(b)
            arrivals.append(time.monotonic())
            got += len(b)
    return blocks, arrivals


def test_is_a_frame_source(log):
    src = ReplaySource(log[0])
    try:
        assert isinstance(src, FrameSource)
        assert src.info == log[1].info and src.state is SourceState.CONNECTING
        assert src.duration_s == pytest.approx(2.0)
    finally:
        src.stop()


def test_plays_everything_in_order_then_stops(log):
    path, block = log
    src = ReplaySource(path, speed=10.0)
    src.start()
    blocks, _ = drain(src, len(block))
    got = FrameBlock.concatenate(blocks)
    assert np.array_equal(got.counts, block.counts)
    assert np.array_equal(got.seq, block.seq)
    assert np.array_equal(got.device_time_us, block.device_time_us)
    deadline = time.monotonic() + 2
    while src.state is not SourceState.STOPPED and time.monotonic() < deadline:
        time.sleep(0.01)
    assert src.state is SourceState.STOPPED and src.at_end
    assert src.state_changes()[-1].reason == "end of recording"
    assert src.state_changes() == []
    assert src.stats.frames == len(block)
    src.resume()  # at the end: plays again from the start
    again, _ = drain(src, 100)
    assert FrameBlock.concatenate(again).seq[0] == block.seq[0]
    assert src.state is SourceState.STREAMING
    src.stop()


def test_4x_is_four_times_as_fast_with_the_gap_intact(log):
    path, block = log
    src = ReplaySource(path, speed=4.0)
    t0 = time.monotonic()
    src.start()
    blocks, arrivals = drain(src, len(block))
    elapsed = arrivals[-1] - t0
    src.stop()
    got = FrameBlock.concatenate(blocks)
    assert np.array_equal(got.seq, block.seq)
    # 2.0 s of recording in 0.5 s; generous tolerance for a loaded machine (1x would take 2 s)
    assert 0.45 < elapsed < 1.0, elapsed
    # the intended delivery times: recorded spacing / 4, the 300 ms hole as 75 ms
    host = got.host_time_s
    assert np.allclose(np.diff(host[:1000]), 0.001 / 4)
    assert host[1000] - host[999] == pytest.approx(0.301 / 4)
    # and no frame arrives before its time at 4x (the hole included): recorded time / 4
    for b, arrived in zip(blocks, arrivals, strict=True):
        last_recorded_s = (int(b.device_time_us[-1]) - int(block.device_time_us[0])) / 1e6
        assert arrived - t0 >= last_recorded_s / 4 - 0.002, (b.seq[-1], arrived - t0)
    first_after_gap = next(a for b, a in zip(blocks, arrivals, strict=True) if b.seq[-1] >= 1300)
    assert first_after_gap - t0 >= 1.3 / 4


def test_seek_lands_on_the_first_frame_at_or_after_the_time(log):
    path, block = log
    t_s = np.where(block.seq < 1000, block.seq, block.seq) / 1000.0  # 1 kHz, gap in seq
    src = ReplaySource(path, paused=True)
    src.start()
    rng = np.random.default_rng(3)
    for target in [0.0, 0.0005, 0.9995, 1.0, 1.1, 1.3, 1.3005, *rng.uniform(0, 1.99, 20)]:
        src.seek(float(target))
        assert src.step(1) == 1
        frame = src.read(0.5)
        k = int(np.searchsorted(t_s, target - 1e-9, side="left"))
        assert frame.seq[0] == block.seq[k], target
        assert np.array_equal(frame.counts[0], block.counts[k])
        assert src.frame_index == k + 1
    src.stop()


def test_seek_is_right_when_events_start_a_chunk_before_its_first_frame(tmp_path):
    """Events written with a block (alert edges at its newest frame) can open the next chunk before
    that chunk's first frame: a seek must still land on the first frame at or after the time."""
    from devices.log import LogWriter

    block = synthetic_block(3000)
    path = tmp_path / "events.mcap"
    with LogWriter(path, block.info, chunk_size=40_000) as w:
        for a in range(0, 3000, 25):
            w.write_block(block.slice(a, a + 25))
            for k in range(8):  # many events after each block, at its newest frame
                w.write_event("alert", f"edge {a} {k}", at_newest_frame=True, alert="stiff_spot",
                              state="raised" if k % 2 == 0 else "cleared", t_s=a / 1000.0)
    with open_recording(path) as rec:
        starts = rec.chunk_start_s
        firsts = [rec.chunk(i).time_s[0] for i in range(rec.chunk_count) if len(rec.chunk(i).time_s)]
        assert any(s < f - 1e-9 for s, f in zip(starts, firsts, strict=False))  # the case is there
    src = ReplaySource(path, paused=True)
    src.start()
    for target in np.linspace(0.0, 2.99, 60):
        src.seek(float(target))
        assert src.frame_index == int(np.ceil(target * 1000 - 1e-6)), target
    src.stop()


def test_pause_step_frame_and_window(log):
    path, block = log
    src = ReplaySource(path, paused=True, window_s=0.1)
    src.start()
    time.sleep(0.1)
    assert src.read(0.05) is None  # paused: nothing plays
    assert src.step() == 1
    assert src.step_window() == 100
    got = src.read(0.1)
    assert len(got) == 101 and np.array_equal(got.seq, block.seq[:101])
    src.resume()
    assert not src.paused
    more, _ = drain(src, 50)
    assert FrameBlock.concatenate(more).seq[0] == block.seq[101]
    src.pause()
    time.sleep(0.05)
    src.read(0.0)
    pos = src.position_s
    time.sleep(0.1)
    assert src.read(0.05) is None and src.position_s == pos
    src.seek(1.95)
    assert src.step(1000) == 50  # only 50 frames left
    assert src.at_end
    src.stop()


def test_loop_repeats_the_range(log):
    path, block = log
    src = ReplaySource(path, speed=10.0, loop=(0.2, 0.3))
    src.seek(0.2)
    src.start()
    blocks, _ = drain(src, 350)
    src.stop()
    seq = FrameBlock.concatenate(blocks).seq[:300]
    assert seq.min() == 200 and seq.max() == 299
    assert np.array_equal(seq, np.tile(np.arange(200, 300), 3))
    assert src.discontinuities >= 2


def test_loop_past_the_end_stops_instead_of_spinning(log):
    src = ReplaySource(log[0], speed=10.0, loop=(5.0, 6.0))
    src.start()
    src.seek(1.9)
    blocks, _ = drain(src, 100, timeout_s=2)
    time.sleep(0.3)
    assert src.state is SourceState.STOPPED
    assert src.read(0.1) is None
    src.stop()


def test_speed_range_and_bad_controls_are_rejected(log):
    src = ReplaySource(log[0])
    for bad in (0.05, 11, float("nan")):
        with pytest.raises(InvalidValueError, match="speed"):
            src.speed = bad
    src.speed = 0.1
    src.speed = 10
    with pytest.raises(InvalidValueError, match="loop"):
        src.set_loop(1.0, 0.5)
    with pytest.raises(InvalidValueError, match="seek"):
        src.seek(float("nan"))
    with pytest.raises(InvalidValueError, match="frames"):
        src.step(0)
    src.stop()
    src.stop()


def test_slow_reader_loses_nothing(log):
    path, block = log
    with open_recording(path) as rec:
        src = ReplaySource(rec, speed=10.0, max_queue_s=0.05)
        src.start()
        time.sleep(0.4)  # far more than the queue holds
        blocks, _ = drain(src, len(block))
        src.stop()
        assert np.array_equal(FrameBlock.concatenate(blocks).seq, block.seq)
        assert rec.frames == len(block)  # not closed by the source: it does not own it


def test_recorded_outage_replays_as_a_stall(tmp_path):
    """A log with a recorded stall: replay says STALLED during it, never STREAMING over silence."""
    from devices.log import LogWriter

    block = synthetic_block(2000, gap_at=1000, gap_frames=1000)  # 1 s of silence at 1.0 s
    path = tmp_path / "outage.mcap"
    with LogWriter(path, block.info) as w:
        w.write_block(block.slice(0, 1000))
        w.write_event("state", "no packet for 250 ms", state="stalled")
        w.write_block(block.slice(1000, 1001))
        w.write_event("state", "packets again", state="streaming")
        w.write_block(block.slice(1001, 2000))
    src = ReplaySource(path, speed=4.0)
    src.start()
    seen = []
    got = 0
    end = time.monotonic() + 10
    while got < 2000 and time.monotonic() < end:
        b = src.read(0.01)
        got += 0 if b is None else len(b)
        seen.append((got, src.state))
    src.stop()
    changes = [(c.state, c.reason) for c in src.state_changes()]
    assert (SourceState.STALLED, "recorded: no packet for 250 ms") in changes
    assert (SourceState.STREAMING, "recorded: packets again") in changes
    stalled_at = [n for n, st in seen if st is SourceState.STALLED]
    assert stalled_at and min(stalled_at) >= 1000 and max(stalled_at) <= 1001
    # seeking into the outage restores the recorded state there
    src2 = ReplaySource(path, paused=True)
    src2.start()
    src2.seek(1.5)
    assert src2.state is SourceState.STALLED
    src2.seek(0.5)
    assert src2.state is SourceState.STREAMING
    src2.stop()


def test_step_window_defaults_to_the_pipeline_window(log):
    from feedback.pipeline import PipelineSettings

    src = ReplaySource(log[0], paused=True)
    src.start()
    assert src.step_window() == round(PipelineSettings().window_s * 1000)
    src.stop()
