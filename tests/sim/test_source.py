"""SimulatedSource: a FrameSource over a generator, paced or as fast as possible."""

import time

import numpy as np
import pytest

from devices.types import FrameSource, SourceState
from sim.forward import TissueSimulator
from sim.phantoms import load_phantom
from sim.source import SimulatedSource


def simulator(seed=1):
    return TissueSimulator(load_phantom("liver-with-tumour"), seed=seed)


def drain(source, deadline_s=20.0):
    blocks = []
    end = time.monotonic() + deadline_s
    while not source.finished and time.monotonic() < end:
        block = source.read(timeout=0.05)
        if block is not None:
            blocks.append(block)
    return blocks


def test_as_fast_as_possible_delivers_every_frame_in_order():
    source = SimulatedSource(simulator(), realtime=False, block_frames=64, max_frames=2000, queue_blocks=4)
    assert isinstance(source, FrameSource)
    assert source.info == simulator().info
    source.start()
    blocks = drain(source)
    assert source.finished
    counts = np.concatenate([b.counts for b in blocks])
    assert counts.shape[0] == 2000
    assert np.array_equal(counts, simulator().generate(2000))  # same frames as the generator itself
    seq = np.concatenate([b.seq for b in blocks])
    assert np.array_equal(seq, np.arange(2000, dtype=np.uint32))
    dev = np.concatenate([b.device_time_us for b in blocks])
    assert dev[1] - dev[0] == 1000  # 1 kHz
    host = np.concatenate([b.host_time_s for b in blocks])
    assert np.all(np.diff(host) >= 0)
    stats = source.stats
    assert stats.frames == 2000 and stats.dropped == 0
    changes = source.state_changes()
    assert [c.state for c in changes] == [SourceState.CONNECTING, SourceState.STREAMING, SourceState.STOPPED]
    assert changes[-1].reason == "finished"
    assert source.state_changes() == []  # drained
    source.stop()
    assert source.read(0.1) is None


def test_realtime_drops_oldest_when_nobody_reads_and_counts_it():
    source = SimulatedSource(simulator(), realtime=True, block_frames=5, queue_blocks=2)
    source.start()
    end = time.monotonic() + 10
    while source.stats.dropped == 0 and time.monotonic() < end:
        time.sleep(0.02)
    source.stop()
    stats = source.stats
    assert stats.dropped > 0
    block = source.read()
    assert block is not None and len(block) <= 10
    assert block.seq[0] > 0  # the oldest frames were the ones dropped
    assert source.state is SourceState.STOPPED


def test_position_moves_while_streaming():
    sim = simulator()
    source = SimulatedSource(sim, realtime=True, block_frames=10)
    with source:
        source.read(timeout=1.0)
        for x in np.linspace(5.0, 55.0, 20):
            source.set_position(x, 12.0)
            time.sleep(0.005)
        block = source.read(timeout=1.0)
        assert block is None or block.counts.shape[1:] == sim.info.shape
        assert source.state is SourceState.STREAMING
    assert sim.position_mm == (55.0, 12.0)
    assert source.state is SourceState.STOPPED
    source.stop()  # idempotent


class Broken:
    def __init__(self, info):
        self.info = info

    def generate(self, n):
        raise RuntimeError("boom")

    def last_jaw_gaps_mm(self):
        return None


def test_a_failing_generator_is_reported_not_live():
    source = SimulatedSource(Broken(simulator().info), realtime=False)
    source.start()
    drain(source, 5.0)
    assert source.state is SourceState.DISCONNECTED
    assert "boom" in source.state_changes()[-1].reason
    source.stop()
    assert source.state is SourceState.DISCONNECTED


@pytest.mark.parametrize("kw", [{"block_frames": 0}, {"max_frames": -1}, {"queue_blocks": 0}])
def test_bad_arguments_name_themselves(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        SimulatedSource(simulator(), **kw)
