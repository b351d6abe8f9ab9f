"""ThreadedSource: the base every frame source builds on, tested through tiny real subclasses."""

import threading
import time

import numpy as np

from devices.threaded_source import ThreadedSource
from devices.types import DeviceInfo, FrameBlock, FrameSource, SourceState, StatusMessage

INFO = DeviceInfo(2, 3, 100.0, (1.0, 1.0), 1.0, "t")


def block(first, n, info=INFO):
    k = np.arange(first, first + n)
    counts = np.broadcast_to(k[:, None, None, None], (n, *info.shape)).astype(np.int16)
    return FrameBlock(info, counts, k.astype(np.uint32), (k * 10_000).astype(np.uint64), np.zeros(n))


class Scripted(ThreadedSource):
    """Runs ``script(self)`` as its worker."""

    def __init__(self, script, **kw):
        super().__init__(**kw)
        self.script = script

    def _run(self):
        self.script(self)


def test_is_a_frame_source_and_a_failing_worker_is_never_live():
    def boom(src):
        src._set_state(SourceState.STREAMING, "up")
        raise RuntimeError("link burnt")

    src = Scripted(boom, max_queued_frames=10)
    assert isinstance(src, FrameSource)
    src.start()
    src._thread.join(5)
    assert src.state is SourceState.DISCONNECTED and "link burnt" in str(src.error)
    src.stop()
    assert src.state is SourceState.DISCONNECTED  # a failure is not turned into a clean stop
    assert [c.state for c in src.state_changes()] == [SourceState.STREAMING, SourceState.DISCONNECTED]
    assert src.state_changes() == []
    assert src.read(1.0) is None  # returns at once: the worker is gone


def test_epochs_are_never_merged_and_overflow_drops_the_oldest_counted():
    def two_streams(src):
        src._describe(INFO)
        src._push(block(0, 4))
        src._push(block(4, 4))
        src._new_epoch()
        src._push(block(100, 3))
        src._push_status(StatusMessage(1, "over-range"))
        src._push(block(103, 4))  # 15 queued, bound 12: the 3 oldest frames go

    src = Scripted(two_streams, max_queued_frames=12)
    src.start()
    src._thread.join(5)
    first, second = src.read(), src.read()
    assert first.seq.tolist() == [3, 4, 5, 6, 7]
    assert second.seq.tolist() == list(range(100, 107))
    assert src.stats.frames == 15 and src.stats.dropped == 3
    assert [m.text for m in src.status_messages()] == ["over-range"]
    src.stop()
    assert src.state is SourceState.STOPPED


def test_wait_blocks_the_worker_until_the_reader_makes_room_and_stop_releases_it():
    pushed = []

    def patient(src):
        for i in range(6):
            if not src._push(block(10 * i, 5), wait=True):
                return
            pushed.append(i)

    src = Scripted(patient, max_queued_frames=10)
    src.start()
    deadline = time.monotonic() + 5
    while len(pushed) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    assert pushed == [0, 1]  # full: the worker waits, nothing is dropped
    assert len(src.read()) == 10
    deadline = time.monotonic() + 5
    while len(pushed) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pushed == [0, 1, 2, 3]
    stopper = threading.Thread(target=src.stop)
    stopper.start()
    stopper.join(5)
    assert not stopper.is_alive() and src.stats.dropped == 0
    assert src.state is SourceState.STOPPED
