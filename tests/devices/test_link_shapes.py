"""Every array shape crosses a real pty: the emulator's encoding, the serial decode, no loss.

The frames carry a counter (CountingGenerator), so every frame read back is
checked against what was sent, and the sequence numbers show that none is
missing. The largest frame (64 x 64, 16384 bytes of counts: exactly the
protocol's maximum payload) runs at 250 Hz here (4 MB/s): the unit test checks
that the biggest packet crosses whole; the 1 kHz rates of every shape, and the
reader's CPU, are `python -m benchmarks.run link`'s (a loaded test machine may
not move 16 MB/s through a pty; see docs/protocol.md).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from devices.emulator import Emulator
from devices.protocol import MAX_PAYLOAD_BYTES
from devices.pty_link import PtyLink
from devices.serial_source import SerialSource
from devices.types import DeviceInfo, FrameBlock, SourceState
from tests.devices.test_serial_source import CountingGenerator, assert_counting_content


def read_once_streaming(src: SerialSource, seconds: float) -> FrameBlock:
    """Wait (up to 30 s) until ``src`` streams, then what it reads over ``seconds``, as one block."""
    deadline = time.monotonic() + 30
    while src.state is not SourceState.STREAMING and time.monotonic() < deadline:
        src.read(0.05)
    blocks = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        b = src.read(0.05)
        if b is not None:
            blocks.append(b)
    return FrameBlock.concatenate(blocks)


@pytest.mark.parametrize("rows, cols, rate_hz", [(1, 1, 1000.0), (3, 7, 1000.0), (16, 8, 1000.0),
                                                 (24, 24, 1000.0), (32, 32, 500.0), (64, 64, 250.0)])
def test_every_shape_crosses_a_real_pty_whole(tmp_path, rows, cols, rate_hz):
    info = DeviceInfo(rows, cols, rate_hz, (2.0**-13, 2.0**-14), 2.5, f"shape-{rows}x{cols}")  # f32-exact
    pty = PtyLink(tmp_path / "sensor")
    pty.open()  # the port is there and the host listens before the device starts to send
    with SerialSource(pty.path) as src, Emulator(pty, CountingGenerator(info), tx_fifo_s=2.0) as emu:
        got = read_once_streaming(src, 1.5)
        stats = src.stats
    assert got.info == info and len(got) > 0.8 * 1.5 * rate_hz
    assert stats.corrupt == 0 and stats.dropped == 0 and emu.packets_dropped == 0
    assert stats.skipped_before_hello == 0  # the emulator opens with a delimiter: its HELLO decodes
    step_us = np.diff(got.device_time_us.astype(np.int64))
    assert np.all(np.abs(step_us - 1e6 / rate_hz) <= 1)  # every frame, none missing
    assert_counting_content(got)


def test_the_largest_frame_is_the_maximum_payload():
    info = DeviceInfo(64, 64, 1000.0, (1.0, 1.0), 1.0)
    assert info.rows * info.cols * info.films * 2 == MAX_PAYLOAD_BYTES == 16384


def test_a_starved_reader_loses_only_whole_packets_and_both_ends_count_them(tmp_path):
    """A reader that stops reading for a second: the emulator's FIFO loses its oldest whole packets
    (never part of one: no corrupt packet), and the reader's seq gaps are exactly those packets."""
    import os
    import tty

    from devices.protocol import StreamDecoder

    info = DeviceInfo(8, 8, 1000.0, (2.0**-13, 2.0**-13), 2.5, "starved")
    pty = PtyLink(tmp_path / "sensor")
    pty.open()
    fd = os.open(pty.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    decoder = StreamDecoder()

    def read_for(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                decoder.feed(os.read(fd, 65536), time.monotonic())
            except BlockingIOError:
                time.sleep(0.002)

    try:
        with Emulator(pty, CountingGenerator(info), tx_fifo_s=0.05) as emu:
            read_for(0.5)
            time.sleep(1.0)  # starved: the pty fills, then the FIFO, then whole packets go
            read_for(1.0)
            lost = emu.packets_dropped
    finally:
        os.close(fd)
    assert lost > 0 and decoder.frames > 500
    assert decoder.corrupt == 0
    assert decoder.dropped == lost  # every packet lost in the FIFO is a seq gap, no more


def test_the_tx_fifo_keeps_the_packet_on_the_wire_and_loses_whole_ones():
    import os
    import tty

    from devices.pty_link import TxFifo

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)
    os.set_blocking(slave, False)
    try:
        fifo = TxFifo()
        packets = [bytes([k + 1]) * 3000 + b"\x00" for k in range(40)]  # 3001 bytes each
        for p in packets:
            fifo.put(p)
        fifo.write_to(master)  # the pty takes some KB; the last byte written is mid-packet
        time.sleep(0.05)
        on_wire = b""
        while True:
            try:
                more = os.read(slave, 1 << 20)
            except BlockingIOError:
                break
            if not more:
                break
            on_wire += more
        assert 0 < len(on_wire) < 40 * 3001 and on_wire[-1] != 0  # a packet is half-written
        waiting = len(fifo)
        lost = fifo.bound(3 * 3001)
        assert lost > 0 and len(fifo) <= 3 * 3001 + 3001 and len(fifo) < waiting
        rest = b""
        for _ in range(200):  # the pty takes a few KB at a time: read, write on, until all is out
            fifo.write_to(master)
            time.sleep(0.002)
            try:
                rest += os.read(slave, 1 << 20)
            except BlockingIOError:
                if not len(fifo):
                    break
        stream = on_wire + rest
        runs = stream.split(b"\x00")[:-1]
        assert all(r in {p[:-1] for p in packets} for r in runs)  # every packet whole
        assert len(runs) == 40 - lost
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("idle_s", [0.6, 0.15])
@pytest.mark.parametrize("rows, cols, rate_hz", [(16, 8, 1000.0), (64, 64, 250.0)])
def test_a_host_that_joins_a_stream_nobody_read_gets_it_from_a_hello_with_no_gap(tmp_path, rows, cols, rate_hz,
                                                                                  idle_s):
    """Nobody reads for idle_s (the pty and the FIFO fill); a host that then opens the port gets a
    HELLO at once and every frame after it: not a 0.25 s old backlog losing packets as it drains,
    nor up to half a second of frames skipped while it waits for the next periodic HELLO. A host
    that opens the port 0.15 s after the stream began (a probe started on the emulator's
    'streaming' line) joins as fresh: it used to inherit 0.15 s of backlog, drain it no faster
    than the stream at 64x64, and lose packets when the FIFO then overflowed."""
    info = DeviceInfo(rows, cols, rate_hz, (2.0**-13, 2.0**-14), 2.5, f"join-{rows}x{cols}")
    pty = PtyLink(tmp_path / "sensor")
    pty.open()
    with Emulator(pty, CountingGenerator(info)) as emu:
        time.sleep(idle_s)
        assert emu.packets_dropped > 0  # nobody read: the FIFO lost what it held
        opened = time.monotonic()
        with SerialSource(pty.path) as src:
            blocks = []
            streaming_after = None
            while time.monotonic() - opened < 1.5:
                b = src.read(0.02)
                if b is not None:
                    blocks.append(b)
                if streaming_after is None and src.state is SourceState.STREAMING:
                    streaming_after = time.monotonic() - opened
            stats = src.stats
        opened_us = (opened - emu.epoch_monotonic_s) * 1e6  # on the emulator's clock
    got = FrameBlock.concatenate(blocks)
    assert streaming_after is not None and streaming_after < 0.3, streaming_after
    assert stats.skipped_before_hello <= 2 and stats.dropped == 0 and stats.corrupt == 0, stats
    step_us = np.diff(got.device_time_us.astype(np.int64))
    assert np.all(np.abs(step_us - 1e6 / rate_hz) <= 1)  # every frame after the HELLO
    assert_counting_content(got)
    # the first frame was fresh when the host joined, not the FIFO's 0.25 s old backlog
    # (its age when the port opened; no time read after the stream, which a loaded host's close
    # of the port would add)
    first_age_s = (opened_us - float(got.device_time_us[0])) * 1e-6
    assert abs(first_age_s) < 0.15, first_age_s


class SlowCountingGenerator(CountingGenerator):
    """A CountingGenerator that takes ``busy_s`` a call, as the 64x64 tissue simulator takes about
    a millisecond on a 2-core machine (a sleep, like numpy's loops, lets other threads run)."""

    def __init__(self, info, busy_s):
        super().__init__(info)
        self.busy_s = busy_s

    def generate(self, n):
        time.sleep(self.busy_s)
        return super().generate(n)


def test_a_slow_generator_does_not_starve_the_pty(tmp_path):
    """The pty holds about 20 KB, a 64x64 frame is 16.4 KB: it must be refilled as soon as the
    reader takes bytes, not once per generated batch. With the frames generated 10 ms at a
    time, an emulator that wrote only between batches moved at most ~20 KB per 10 ms (2 MB/s)
    of a 4 MB/s stream, its FIFO overflowed and it lost packets; its writer thread keeps up."""
    info = DeviceInfo(64, 64, 250.0, (2.0**-13, 2.0**-14), 2.5, "slow-64x64")
    pty = PtyLink(tmp_path / "sensor")
    pty.open()
    with SerialSource(pty.path) as src, Emulator(pty, SlowCountingGenerator(info, 0.010)) as emu:
        got = read_once_streaming(src, 2.0)
        stats = src.stats
    assert len(got) > 0.8 * 2.0 * info.sample_rate_hz, len(got)
    assert stats.corrupt == 0 and stats.dropped == 0 and emu.packets_dropped == 0, (stats, emu.packets_dropped)
    step_us = np.diff(got.device_time_us.astype(np.int64))
    assert np.all(np.abs(step_us - 1e6 / info.sample_rate_hz) <= 1)
    assert_counting_content(got)


def test_a_host_whose_open_flushed_the_joining_hello_gets_another_at_once(tmp_path):
    """A host's open lets the pty take bytes, the emulator answers the join with a HELLO, and
    the open's flush (pyserial's always flushes) can throw that HELLO away. With the periodic
    HELLO a second away, such a host skipped up to that second of frames; the stream's first
    HELLO is repeated after HELLO_AGAIN_S. Here the host drains and discards what arrives in
    its first 30 ms (the HELLO that answered its join among it), as the flush would."""
    import os

    from devices.emulator import HELLO_AGAIN_S
    from devices.protocol import KIND_HELLO, decode_packet

    info = DeviceInfo(16, 8, 1000.0, (2.0**-13, 2.0**-14), 2.5, "flushed-join")
    pty = PtyLink(tmp_path / "sensor")
    pty.open()
    with Emulator(pty, CountingGenerator(info), hello_interval_s=1.0):
        time.sleep(0.4)  # nobody reads: the port counts as unread, a reader will be a join
        fd = os.open(pty.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            def drain(seconds):
                got, end = bytearray(), time.monotonic() + seconds
                while time.monotonic() < end:
                    try:
                        got += os.read(fd, 65536)
                    except BlockingIOError:
                        time.sleep(0.001)
                return bytes(got)

            flushed = drain(0.03)
            kept = drain(0.3)
        finally:
            os.close(fd)
    kinds = [decode_packet(run).kind for run in flushed.split(b"\x00")[1:-1] if run]
    assert KIND_HELLO in kinds  # the join was answered at once (what the flush threw away)
    runs = kept.split(b"\x00")
    after = [decode_packet(run).kind for run in runs[1:-1] if run]
    assert len(after) > 200  # the stream went on
    first = after.index(KIND_HELLO) if KIND_HELLO in after else None
    # the repeat comes HELLO_AGAIN_S after the first; a periodic HELLO would be a second away
    assert first is not None and first < (HELLO_AGAIN_S + 0.05) * info.sample_rate_hz, first


def test_the_tx_fifo_waits_for_room_until_a_deadline_and_says_when_bytes_were_last_taken():
    """``write_to(fd, until_s)``: with a host reading it empties the FIFO, waiting for room; with none it gives
    up at the deadline, and the time it returns is when the pty last took bytes, not the deadline (the
    emulator counts a port unread from it)."""
    import os
    import threading
    import tty

    from devices.pty_link import TxFifo

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)
    try:
        packets = [bytes([k % 250 + 1]) * 999 + b"\x00" for k in range(100)]  # 100 KB: 8x what a pty holds
        fifo = TxFifo()
        fifo.put(b"".join(packets))
        assert fifo.write_to(master, time.monotonic() + 0.15) is not None  # nobody reads: the pty fills
        before_s = time.monotonic()
        assert fifo.write_to(master, before_s + 0.1) is None and time.monotonic() - before_s >= 0.09
        held = len(fifo)
        assert 0 < held < 100 * 1000
        got = bytearray()
        reader = threading.Thread(target=lambda: [got.extend(os.read(slave, 65536)) for _ in iter(
            lambda: len(got) < 100 * 1000, False)], daemon=True)
        reader.start()
        taken_s = fifo.write_to(master, time.monotonic() + 20.0)
        reader.join(20.0)
        assert len(fifo) == 0 and taken_s is not None and taken_s <= time.monotonic()
        assert bytes(got) == b"".join(packets)
        fifo.put(b"x" * 10 + b"\x00")
        assert fifo.write_to(master) is not None and len(fifo) == 0  # no deadline: what the pty takes now
    finally:
        os.close(master)
        os.close(slave)
