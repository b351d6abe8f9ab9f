"""SerialSource against the emulator and raw ptys: real serial I/O, no stubs.

Behavioural deadlines (stalled within 0.3 s, disconnected within 0.5 s, streaming
again within 2 s) are checked on the timestamps the source and emulator record
for the events themselves, and polled with generous test timeouts, so a loaded
machine slows the test down without making it flaky.
"""

import contextlib
import os
import time
import tty

import numpy as np
import pytest

from devices.emulator import Emulator, Fault, SyntheticGenerator, default_info
from devices.errors import DeviceError
from devices.protocol import encode_frames, encode_hello
from devices.serial_source import SerialSource
from devices.types import DeviceInfo, FrameBlock, FrameSource, SourceState


class CountingGenerator:
    """Frame k holds k mod 30000 on channel 0 and -(k mod 30000) on channel 1, every taxel (a force-only
    device's one channel: k mod 30000)."""

    def __init__(self, info):
        self._info = info
        self.next = 0

    @property
    def info(self):
        return self._info

    def last_jaw_gaps_mm(self):
        return None

    def generate(self, n):
        k = (self.next + np.arange(n)) % 30000
        self.next += n
        out = np.empty((n, *self._info.shape), np.int16)
        out[..., 0] = k[:, None, None]
        if self._info.films == 2:
            out[..., 1] = -k[:, None, None]
        return out


def wait_for(predicate, timeout_s=10.0, poll_s=0.01):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def drain(source, seconds):
    blocks = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = source.read(timeout=0.05)
        if b is not None:
            blocks.append(b)
    return blocks


def first(changes, state, after_s=-np.inf):
    return next(c for c in changes if c.state is state and c.host_time_s >= after_s)


@pytest.fixture
def link(tmp_path):
    return str(tmp_path / "sensor")


@pytest.fixture
def emulator(link):
    info = DeviceInfo(16, 8, 1000.0, (1e-4, 1e-4), 2.5, "test")
    # a deep transmit FIFO (1 s at 1 kHz): a starved reader on a loaded machine loses nothing
    emu = Emulator(link, CountingGenerator(info), hello_interval_s=0.2, tx_fifo_s=1.0)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def source(emulator):
    src = SerialSource(emulator.link_path)
    src.start()
    yield src
    src.stop()


def assert_counting_content(block: FrameBlock):
    """Each frame is what a CountingGenerator made: its counter moves with device time (1 per sample)."""
    k = block.counts[:, 0, 0, 0].astype(np.int64)
    steps = np.rint(np.diff(block.device_time_us.astype(np.int64)) * block.info.sample_rate_hz / 1e6)
    np.testing.assert_array_equal(np.diff(k) % 30000, steps.astype(np.int64) % 30000)
    np.testing.assert_array_equal(block.counts[..., 0], np.broadcast_to(k[:, None, None], block.counts.shape[:3]))
    np.testing.assert_array_equal(block.counts[..., 1], -block.counts[..., 0])


def test_serial_source_is_a_frame_source(link):
    assert isinstance(SerialSource(link), FrameSource)


def test_frames_arrive_in_order_with_right_stats(source):
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    assert source.info.device_id == "test" and source.info.shape == (16, 8, 2)
    drain(source, 0.1)
    before = source.stats
    blocks = drain(source, 1.0)
    after = source.stats
    got = FrameBlock.concatenate(blocks)
    assert len(got) > 100  # about 1000; fewer only when the machine starves the reader
    assert np.all(np.diff(got.seq.astype(np.int64)) >= 1)
    step_ms = np.diff(got.device_time_us.astype(np.int64)) / 1000
    assert np.all(step_ms == np.rint(step_ms)) and np.all(step_ms >= 1)
    assert_counting_content(got)
    assert np.all(np.diff(got.host_time_s) >= 0)
    assert after.frames - before.frames == len(got)
    # every frame is there unless the machine starved the reader long enough to overflow
    # the emulator's transmit FIFO (as a real device's would): then every loss is counted
    missing = int(np.sum(step_ms - 1))
    assert after.dropped - before.dropped >= missing
    if missing == 0:
        assert after.corrupt == before.corrupt and after.dropped == before.dropped
    assert after.reconnects == 0
    assert not got.counts.flags.writeable


def test_stall_is_seen_within_0_3_s_and_recovers(emulator, source):
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    blocks = drain(source, 0.1)
    source.state_changes()
    emulator.inject(Fault("stall", 0.6))
    blocks += drain(source, 0.4)
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    changes = source.state_changes()
    stalled = first(changes, SourceState.STALLED)
    last_arrival = max(b.host_time_s[-1] for b in blocks if b.host_time_s[-1] <= stalled.host_time_s)
    assert stalled.host_time_s - last_arrival <= 0.3
    assert stalled.host_time_s - last_arrival >= 0.25
    resumed = first(changes, SourceState.STREAMING, stalled.host_time_s)
    assert resumed.host_time_s > stalled.host_time_s


def test_disconnect_and_reappearance(emulator, source):
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    drain(source, 0.1)
    source.state_changes()
    emulator.inject(Fault("disconnect", 0.4))
    assert wait_for(lambda: source.state is SourceState.DISCONNECTED)
    old = drain(source, 0.05)
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    changes = source.state_changes()
    gone = first(changes, SourceState.DISCONNECTED)
    assert gone.host_time_s - emulator.disconnected_at_s <= 0.5
    back = first(changes, SourceState.STREAMING, gone.host_time_s)
    assert back.host_time_s - emulator.reconnected_at_s <= 2.0
    assert source.stats.reconnects == 1
    new = drain(source, 0.3)
    assert new
    # nothing from the old link is delivered as new: the new connection starts over
    for b in new:
        assert b.host_time_s[0] >= emulator.reconnected_at_s
        assert b.device_time_us[0] < 10_000_000
    assert all(b.host_time_s[-1] <= gone.host_time_s for b in old)
    assert_counting_content(FrameBlock.concatenate(new))


def test_corruption_over_the_pty_is_counted_and_never_delivered(link):
    info = default_info(16, 8, 1000.0)
    faults = [Fault("bitflip", 2, every_s=0.05), Fault("garbage", 50, every_s=0.1), Fault("drop", 1, every_s=0.07)]
    gen = CountingGenerator(info)
    with Emulator(link, gen, faults=faults, hello_interval_s=0.2), SerialSource(link) as src:
        assert wait_for(lambda: src.state is SourceState.STREAMING)
        blocks = drain(src, 1.0)
        stats = src.stats
    got = FrameBlock.concatenate(blocks)
    assert len(got) > 100
    assert_counting_content(got)  # a corrupted frame never reaches the consumer
    assert stats.corrupt >= 5 and stats.dropped >= 5


def test_status_messages_are_delivered_and_drained(emulator, source):
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    emulator.inject(Fault("status", 2))
    emulator.inject(Fault("status", 101))
    got = []
    assert wait_for(lambda: got.extend(source.status_messages()) or len(got) >= 2)
    assert [(m.code, m.text) for m in got] == [(2, "amplifier saturated"), (101, "vendor status")]
    assert got[0].host_time_s <= time.monotonic() and got[0].device_time_us > 0
    assert source.status_messages() == []


def _raw_pty(tmp_path):
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = str(tmp_path / "raw")
    os.symlink(os.ttyname(slave), path)
    return master, slave, path


def test_shape_change_returns_old_shape_first_and_stale_bytes_are_flushed(tmp_path):
    master, slave, path = _raw_pty(tmp_path)
    a = DeviceInfo(2, 2, 100.0, (1.0, 1.0), 1.0, "a")
    b = DeviceInfo(3, 1, 100.0, (1.0, 1.0), 1.0, "b")
    try:
        os.write(master, b"\x00" + encode_hello(a, 0, 0) + encode_frames(np.zeros((5, 2, 2, 2), np.int16), 1, range(5)))
        src = SerialSource(path)
        src.start()
        try:
            za = np.full((3, 2, 2, 2), 7, np.int16)
            zb = np.full((4, 3, 1, 2), 9, np.int16)
            os.write(master, b"\x00" + encode_hello(a, 100, 0) + encode_frames(za, 101, [1, 2, 3])
                     + encode_hello(b, 104, 4) + encode_frames(zb, 105, [5, 6, 7, 8]))
            assert wait_for(lambda: src.stats.frames == 7)
            first_block, second_block = src.read(1.0), src.read(1.0)
            assert first_block.info == a and first_block.seq.tolist() == [101, 102, 103]
            assert second_block.info == b and second_block.seq.tolist() == [105, 106, 107, 108]
            assert src.read(0.05) is None
            assert src.info == b
        finally:
            src.stop()
        assert src.state is SourceState.STOPPED
    finally:
        os.close(master)
        os.close(slave)


def test_bounded_queue_drops_oldest_and_counts_them(tmp_path):
    master, slave, path = _raw_pty(tmp_path)
    info = DeviceInfo(1, 1, 1000.0, (1.0, 1.0), 1.0)
    try:
        with SerialSource(path, max_queued_frames=50) as src:
            os.write(master, b"\x00" + encode_hello(info, 0, 0))
            for i in range(10):
                os.write(master, encode_frames(np.zeros((20, 1, 1, 2), np.int16), 1 + 20 * i, range(20)))
                time.sleep(0.01)
            assert wait_for(lambda: src.stats.frames == 200)
            kept = []
            while (blk := src.read(0.1)) is not None:
                kept.append(blk)
            got = FrameBlock.concatenate(kept)
            assert len(got) == 50
            np.testing.assert_array_equal(got.seq, np.arange(151, 201))  # the newest frames are kept
            assert src.stats.dropped == 150
    finally:
        os.close(master)
        os.close(slave)


def test_missing_port_is_one_clear_error(tmp_path):
    path = str(tmp_path / "nothing-here")
    src = SerialSource(path)
    with pytest.raises(DeviceError, match="nothing-here"):
        src.start()
    assert src.state is SourceState.STOPPED


def test_wait_for_port_then_stream_when_it_appears(link):
    src = SerialSource(link, wait_for_port=True)
    src.start()
    try:
        assert src.state is SourceState.DISCONNECTED
        with Emulator(link, SyntheticGenerator(default_info(4, 4, 200.0)), hello_interval_s=0.2):
            assert wait_for(lambda: src.state is SourceState.STREAMING)
            assert wait_for(lambda: src.read(0.1) is not None)
    finally:
        src.stop()
    assert src.state is SourceState.STOPPED


def test_stop_is_prompt_and_idempotent(source):
    assert wait_for(lambda: source.state is SourceState.STREAMING)
    t = time.monotonic()
    source.stop()
    source.stop()
    assert time.monotonic() - t < 2.0
    assert source.state is SourceState.STOPPED


def test_emulator_link_is_removed_on_stop(link):
    emu = Emulator(link)
    emu.start()
    assert os.path.islink(link) and os.readlink(link).startswith("/dev/pts/")
    emu.stop()
    assert not os.path.lexists(link)


def test_emulator_never_replaces_a_file(tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(ValueError, match="notes.txt"):
        Emulator(str(precious)).start()
    assert precious.read_text() == "keep me"


def test_portable_pyserial_read_path_streams_too(link, monkeypatch):
    import devices.serial_source as serial_source

    monkeypatch.setattr(serial_source, "_posix_fd", lambda port: None)
    info = DeviceInfo(4, 4, 500.0, (1e-4, 1e-4), 2.5, "portable")
    with Emulator(link, CountingGenerator(info), hello_interval_s=0.2), SerialSource(link) as src:
        assert wait_for(lambda: src.state is SourceState.STREAMING)
        blocks = drain(src, 0.5)
    got = FrameBlock.concatenate(blocks)
    assert len(got) > 50 and got.info.device_id == "portable"
    assert_counting_content(got)


def test_fault_specs_parse_and_reject_nonsense():
    assert Fault.parse("bitflip=3@0.5") == Fault("bitflip", 3, 0.5)
    assert Fault.parse("disconnect=1@10+5") == Fault("disconnect", 1.0, 10.0, 5.0)
    assert Fault.parse("stall").value == 0.5
    for bad in ("wobble", "bitflip=x", "bitflip=1.5", "stall=-1", "drop=1@0",
                "garbage=100000000000", "status=70000", "bitflip=1e308", "stall=1e308"):
        with pytest.raises(ValueError, match="fault"):
            Fault.parse(bad)


def test_synthetic_generator_is_documented_signal():
    info = default_info(16, 8, 1000.0)
    gen = SyntheticGenerator(info, noise_counts=0.0)
    counts = gen.generate(100).astype(float)
    assert counts.shape == (100, 16, 8, 2)
    # ratio of rigid to total film follows the spatial ratio map, peak near 60 % of the length
    amp = np.abs(counts).max(axis=0)
    ratio = amp[..., 0] / amp[..., 1]
    np.testing.assert_allclose(ratio, gen.ratio, atol=2e-3)
    r, c = np.unravel_index(np.argmax(gen.ratio), gen.ratio.shape)
    assert (r, c) in {(9, 3), (9, 4)}
    again = SyntheticGenerator(info, noise_counts=0.0)
    np.testing.assert_array_equal(again.generate(100), counts.astype(np.int16))


def test_a_link_that_cannot_be_made_is_one_error_and_leaks_no_fds(tmp_path):
    link = tmp_path / "no-such-dir" / "sensor"
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(3):
        with pytest.raises(ValueError, match="cannot create the link") as info:
            Emulator(str(link)).start()
        assert str(link) in str(info.value)
    assert len(os.listdir("/proc/self/fd")) == before


@pytest.mark.parametrize("before_s", [0.005, 0.0001])
def test_start_lowers_the_switch_interval_and_never_raises_it(emulator, before_s):
    """The reader must get the GIL within a fraction of a millisecond beside a busy thread (64x64 at 1 kHz)."""
    import sys

    from devices.serial_source import READER_SWITCH_INTERVAL_S

    saved = sys.getswitchinterval()
    sys.setswitchinterval(before_s)
    try:
        src = SerialSource(emulator.link_path)
        src.start()
        try:
            assert sys.getswitchinterval() == pytest.approx(min(before_s, READER_SWITCH_INTERVAL_S))
            assert READER_SWITCH_INTERVAL_S <= 0.001
        finally:
            src.stop()
    finally:
        sys.setswitchinterval(saved)


def test_a_read_that_fills_the_tty_buffer_takes_what_else_waits_in_one_piece():
    """64x64 fills a tty read four times a frame: the worker takes the rest at once, in order."""
    from devices.serial_source import TTY_BUFFER_BYTES, _drain

    master, slave = os.openpty()
    try:
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        os.set_blocking(slave, False)
        sent = bytearray()
        chunk = bytes(range(256)) * 16  # 4 KiB
        with contextlib.suppress(BlockingIOError):
            while len(sent) < 6 * TTY_BUFFER_BYTES:
                sent += chunk[:os.write(master, chunk)]
        time.sleep(0.05)
        first = os.read(slave, 65536)
        assert len(first) >= TTY_BUFFER_BYTES - 256, "a tty read returned less than its buffer"
        got = _drain(slave, first)
        assert len(got) > len(first)
        assert bytes(got) == bytes(sent[:len(got)])
        short = b"\x00\x01"
        assert _drain(slave, short) is short  # a short read is not extended
    finally:
        os.close(master)
        os.close(slave)
