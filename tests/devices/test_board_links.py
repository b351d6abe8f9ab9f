"""Boards of a device file's [wire] on a real pty: an independent board's frames, fuzzed bytes, faults.

The board of ``tests/board_emulator.py`` is written apart from Palpate (it
imports nothing of devices/): what the serial source delivers from it must be
the frames it sent, each one whole, in order, and with damage exactly the
intact ones, the rest counted.
"""

import time

import numpy as np
import pytest

from devices.emulator import Emulator, Fault
from devices.serial_source import SerialSource
from devices.types import DeviceInfo, FrameBlock, SourceState
from feedback.device_config import load_device_config
from tests import board_emulator as board
from tests.devices.test_serial_source import CountingGenerator

# name: (encode, rows, cols, films, rate, [wire], lo, span, expected counts from the board's values)
BOARDS = {
    "csv lines": ("csv_line", 4, 4, 2, 200.0, '[wire]\nformat = "text"\nline_ending = "crlf"\n'
                  'delimiter = ","\n', -2000, 4000, lambda v, s: v.reshape(s)),
    "15x14 matrix, a line per row": (
        "matrix_rows:14", 15, 14, 1, 50.0, '[wire]\nformat = "text"\nlines_per_frame = 15\n'
        'frame_marker = "frame"\n', -2000, 4000, lambda v, s: v.reshape(s)),
    "tabs, no line end": ("tabs_no_line_end", 2, 3, 2, 100.0, '[wire]\nformat = "text"\n'
                          'line_ending = "none"\ndelimiter = "tab"\n', -2000, 4000, lambda v, s: v.reshape(s)),
    "3-byte sync, 512 big-endian uint16": (
        "sync3_uint16_be", 16, 16, 2, 200.0, '[wire]\nformat = "binary"\nsync = "A5 5A 01"\n'
        'value_type = "uint16"\nbyte_order = "big"\noffset = -2000\n', 0, 4000, lambda v, s: v.reshape(s) - 2000),
    "counter and CRC-16": ("seq_crc16", 8, 4, 2, 500.0, '[wire]\nformat = "binary"\nsync = "AA 55"\n'
                           'header = [{field = "seq", type = "uint16"}]\nchecksum = "crc16"\n', -2000, 4000,
                           lambda v, s: v.reshape(s)),
    "float32, length, CRC-32, columns": (
        "crc32_frame", 3, 3, 1, 100.0, '[wire]\nformat = "binary"\nsync = [0xFE]\nvalue_type = "float32"\n'
        'order = "column-major"\nheader = [{field = "length", type = "uint32"}]\nchecksum = "crc32"\n'
        'checksum_from = "sync"\n', -2000, 4000, lambda v, s: np.transpose(v.reshape(s[1], s[0], s[2]), (1, 0, 2))),
    "NMEA-like lines with a counter": (
        "nmea_line", 16, 8, 2, 100.0, '[wire]\nformat = "text"\nline_ending = "crlf"\ndelimiter = ","\n'
        'prefix = "$"\nleading = ["seq"]\nchecksum = "xor8"\n', -2000, 4000, lambda v, s: v.reshape(s)),
}


def device_file(tmp_path, name):
    _enc, rows, cols, films, rate, wire, *_ = BOARDS[name]
    path = tmp_path / "board.toml"
    path.write_text(board.device_file_text(rows, cols, films, rate, wire))
    return path


def read_for(source, seconds):
    deadline = time.monotonic() + 30
    while source.state is not SourceState.STREAMING:
        assert time.monotonic() < deadline, source.state_changes()
        time.sleep(0.01)
    blocks, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        b = source.read(timeout=0.05)
        if b is not None:
            blocks.append(b)
    return FrameBlock.concatenate(blocks)


def board_numbers(got: FrameBlock, sent, expected) -> list[int]:
    """The board's frame number of each delivered frame, found by its content (each is checked whole;
    the pattern repeats after thousands of frames: the first number after the previous frame's)."""
    shape = got.info.shape
    by_content: dict[bytes, list[int]] = {}
    for k, v, _damaged in sent:
        by_content.setdefault(expected(v, shape).astype(np.int16).tobytes(), []).append(k)
    numbers = []
    for i, frame in enumerate(got.counts):
        ks = by_content.get(frame.tobytes())
        assert ks, f"frame {i} of {len(got)} is none the board sent: {frame.ravel()[:8]}"
        after = [k for k in ks if not numbers or k > numbers[-1]]
        numbers.append(after[0] if after else ks[0])
    return numbers


@pytest.mark.parametrize("name", list(BOARDS))
def test_an_independent_boards_frames_arrive_as_it_sent_them(tmp_path, name):
    encode, rows, cols, films, rate, _wire, lo, span, expected = BOARDS[name]
    device = load_device_config(device_file(tmp_path, name))
    link = str(tmp_path / "board")
    with board.Board(link, encode, rows * cols * films, rate, lo=lo, span=span) as b, \
            SerialSource.for_wire(link, device.wire, device.info) as src:
        got = read_for(src, 2.0)
        stats = src.stats
    sent = b.frames_sent()
    numbers = board_numbers(got, sent, expected)
    assert len(got) >= rate  # at least a second's worth
    sent_in_span = [k for k, _v, _d in sent if numbers[0] <= k <= numbers[-1]]
    assert numbers == sent_in_span  # each frame the board sent, once, in order
    assert sent_in_span == list(range(numbers[0], numbers[-1] + 1)), "the board lost frames (a host far behind)"
    assert stats.corrupt == 0 and stats.dropped == 0, stats
    assert got.info == device.info
    step_us = np.diff(got.device_time_us.astype(np.int64))
    assert np.all(np.abs(step_us - 1e6 / rate) <= 1), step_us  # one period apart: the nominal rate


@pytest.mark.parametrize("name, keep_tail", [("counter and CRC-16", 0), ("NMEA-like lines with a counter", 2)])
def test_fuzzed_bytes_from_an_independent_board_give_exactly_the_intact_frames(tmp_path, name, keep_tail):
    """A tenth of the frames damaged (a bit, a byte lost, bytes inserted; never a line end): every intact
    frame is delivered, no damaged one, and every damaged one is counted lost."""
    encode, rows, cols, films, rate, _wire, lo, span, expected = BOARDS[name]
    device = load_device_config(device_file(tmp_path, name))
    link = str(tmp_path / "board")
    with board.Board(link, encode, rows * cols * films, rate, lo=lo, span=span, damage=0.1,
                     keep_tail=keep_tail, seed=5) as b, \
            SerialSource.for_wire(link, device.wire, device.info) as src:
        got = read_for(src, 3.0)
        stats = src.stats
    sent = b.frames_sent()
    numbers = board_numbers(got, [s for s in sent if not s[2]], expected)
    first, last = numbers[0], numbers[-1]
    span_sent = [(k, damaged) for k, _v, damaged in sent if first <= k <= last]
    intact = [k for k, damaged in span_sent if not damaged]
    damaged = len(span_sent) - len(intact)
    assert numbers == intact  # exactly the intact frames, in order
    assert got.seq.astype(np.int64).tolist() == [k + (got.seq[0] - first) for k in intact]
    assert damaged >= 10 and stats.corrupt >= damaged // 2, (damaged, stats)
    assert stats.dropped == damaged and stats.dropped_inferred == 0, (damaged, stats)


def test_a_pause_of_a_board_without_a_counter_is_inferred_from_arrival(tmp_path):
    """No counter, no clock: 0.3 s without frames from a 200 Hz board is 60 frames lost, inferred."""
    fmt, rows, cols, films, rate, _wire, lo, span, expected = BOARDS["csv lines"]
    device = load_device_config(device_file(tmp_path, "csv lines"))
    link = str(tmp_path / "board")
    with board.Board(link, fmt, rows * cols * films, rate, lo=lo, span=span, pause=(1.5, 60)) as b, \
            SerialSource.for_wire(link, device.wire, device.info) as src:
        got = read_for(src, 2.5)
        stats = src.stats
    numbers = board_numbers(got, b.frames_sent(), expected)
    i = int(np.flatnonzero(np.diff(numbers) > 1)[0]) + 1
    assert numbers[i] - numbers[i - 1] == 61  # the board left out 60 frames
    # the device time skips the frames lost (placed a read later: within the next 10 frames)
    span_us = int(got.device_time_us[i + 10]) - int(got.device_time_us[i - 1])
    assert abs(stats.dropped_inferred - 60) <= 2 and stats.dropped == stats.dropped_inferred, stats
    assert abs(span_us - 71 * 5000) <= 2 * 5000, span_us


@pytest.mark.parametrize("wire", [
    '[wire]\nformat = "text"\nleading = ["seq"]\nchecksum = "crc16"\ndelimiter = ","\nprefix = "$"\n',
    '[wire]\nformat = "binary"\nsync = "AA 55"\nheader = [{field = "seq", type = "uint16"}]\nchecksum = "crc16"\n',
])
def test_palpates_emulator_with_faults_gives_only_intact_frames_and_counts_the_rest(tmp_path, wire):
    """Two bits flipped at a time (an XOR of a line misses two flips of one bit: CRC-16 lines here), bytes
    lost, garbage: no damaged frame reaches the consumer, and what is lost is counted."""
    path = tmp_path / "board.toml"
    path.write_text(board.device_file_text(6, 4, 2, 500.0, wire))
    device = load_device_config(path)
    link = str(tmp_path / "board")
    faults = [Fault("bitflip", 2, every_s=0.05), Fault("garbage", 40, every_s=0.1), Fault("drop", 1, every_s=0.07)]
    with Emulator(link, CountingGenerator(device.info), encoder=device.wire.encoder(device.info), faults=faults,
                  tx_fifo_s=1.0) as emu, SerialSource.for_wire(link, device.wire, device.info) as src:
        got = read_for(src, 2.0)
        stats = src.stats
        sent = emu.frames_sent
    k = got.counts[:, 0, 0, 0].astype(np.int64)
    np.testing.assert_array_equal(got.counts[..., 0], np.broadcast_to(k[:, None, None], got.counts.shape[:3]))
    np.testing.assert_array_equal(got.counts[..., 1], -got.counts[..., 0])
    seq = got.seq.astype(np.int64)
    assert np.all(seq % 30000 == k)  # every frame is the one its counter says
    assert stats.corrupt >= 5 and stats.dropped >= 5 and stats.dropped_inferred == 0, stats
    assert len(got) + stats.dropped == seq[-1] - seq[0] + 1  # delivered and lost make the span
    assert sent > len(got)


def test_a_status_fault_is_refused_for_a_board_without_status(tmp_path):
    path = tmp_path / "board.toml"
    path.write_text(board.device_file_text(2, 2, 2, 100.0, '[wire]\nformat = "text"\n'))
    device = load_device_config(path)
    with pytest.raises(ValueError, match="this board's wire format has no STATUS messages"):
        Emulator(str(tmp_path / "x"), CountingGenerator(device.info), encoder=device.wire.encoder(device.info),
                 faults=[Fault("status", 1)])


def test_a_force_only_board_through_palpates_emulator(tmp_path):
    path = tmp_path / "pad.toml"
    path.write_text(board.device_file_text(3, 5, 1, 200.0, '[wire]\nformat = "binary"\nsync = "AA"\n'
                                           'header = [{field = "seq", type = "uint8"}]\nchecksum = "sum8"\n'))
    device = load_device_config(path)
    assert device.info == DeviceInfo(3, 5, 200.0, (1e-5,), 1.0, "independent-board", films=1)
    link = str(tmp_path / "pad")
    with Emulator(link, CountingGenerator(device.info), encoder=device.wire.encoder(device.info)), \
            SerialSource.for_wire(link, device.wire, device.info) as src:
        got = read_for(src, 1.0)
        stats = src.stats
    assert got.counts.shape[1:] == (3, 5, 1) and stats.corrupt == 0 and stats.dropped == 0
    assert np.all(np.diff(got.counts[:, 0, 0, 0].astype(np.int64)) % 30000 == 1)
