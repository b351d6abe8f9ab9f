"""The emulator's precomputed stream: a frame cycle, its packets encoded once, the same bytes as encoding each frame.

What would catch a wrong answer: every encoded cycle is compared byte for byte
with its format's own encoder (hypothesis over every text and binary option,
protocol v1 over payloads with no zero byte, zeros at the ends and runs of
nonzero bytes around COBS's 254), every tail checksum with the checksum of the
whole, and a noise-free simulator's cycle with the live simulator run until it
has forgotten its start.
"""

import os
import select
import time
import tty

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.decoders.checksums import KINDS, TailChecksum, checksum
from devices.decoders.cycles import ReencodedCycle, V1Cycle
from devices.decoders.v1 import V1Encoder
from devices.emulator import Emulator, SyntheticGenerator, default_info
from devices.frame_cycle import CycleGenerator, FrameCycle
from devices.protocol import StreamDecoder, encode_frames
from devices.types import FrameBlock
from sim.films import FilmModel
from sim.forward import tissue_generator
from sim.grasp import GraspProfile
from tests.devices.test_board_formats import binary_wires, config, counts_for, text_wires, wire_toml


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(KINDS), head=st.binary(max_size=40), tails=st.lists(st.binary(max_size=300), min_size=1,
                                                                                   max_size=12))
def test_a_tail_checksum_is_the_checksum_of_head_and_tail(kind, head, tails):
    one, many = TailChecksum(kind), TailChecksum(kind)
    for tail in tails:
        one.add(tail)
    same_length = [t.ljust(len(tails[0]), b"\x07")[:len(tails[0])] for t in tails] * 2  # add_many: equal lengths
    many.add_many(np.frombuffer(b"".join(same_length), np.uint8).reshape(len(same_length), -1))
    for i, tail in enumerate(tails):
        assert one.value(head, i) == checksum(kind, head + tail)
    for i, tail in enumerate(same_length):
        assert many.value(head, i) == checksum(kind, head + tail)


def _v1_payload_cases():
    rng = np.random.default_rng(5)
    shape = (40, 8, 2)  # 1280 payload bytes
    cases = [np.full((1, *shape), 0x0101, np.int16),  # no zero byte at all
             np.zeros((1, *shape), np.int16)]  # every byte zero
    edge = np.full((1, *shape), 0x0101, np.int16)
    edge.reshape(-1)[0] = 0x0100  # a zero as the first payload byte
    edge.reshape(-1)[-1] = 0x0001  # and as the last
    cases.append(edge)
    for run in (253, 254, 255, 508, 509):  # nonzero runs about COBS's 254-byte blocks, after a zero
        c = np.full((1, *shape), 0x0101, np.int16).reshape(-1).view(np.uint8).copy()
        c[3] = 0
        c[4 + run] = 0
        c[4 + run + 254] = 0
        cases.append(c.view(np.int16).reshape(1, *shape))
    cases.append(rng.integers(-300, 300, (30, *shape)).astype(np.int16))
    cases.append(rng.integers(-32768, 32767, (30, *shape), endpoint=True).astype(np.int16))
    return cases


@pytest.mark.parametrize("counts", _v1_payload_cases())
def test_v1_cycle_frames_are_the_protocol_encoders_bytes(counts):
    cycle = V1Cycle(counts)
    rows = np.array([len(counts) - 1, 0, *range(len(counts))])
    for first_seq, t0 in ((0, 0), (2**32 - 3, 2**40 + 12345)):  # seq wraps, times of many bytes
        times = t0 + np.arange(rows.size, dtype=np.uint64) * 1000
        want = encode_frames(counts[rows], first_seq, times)
        assert b"".join(cycle.frames(rows, first_seq, times)) == want
        seqs = [first_seq + 2 * k for k in range(rows.size)]  # numbers skipped (JAWs between frames)
        each = [encode_frames(counts[r:r + 1], q, times[k:k + 1]) for k, (r, q) in enumerate(zip(rows, seqs,
                                                                                                  strict=True))]
        assert cycle.frames(rows, seqs, times) == each
        assert ReencodedCycle(V1Encoder(), counts).frames(rows, seqs, times) == each  # a live generator's way


@settings(max_examples=120, deadline=None)
@given(spec=text_wires(), seed=st.integers(0, 2**32 - 1), first_seq=st.integers(0, 2**32 - 1))
def test_text_cycle_frames_are_the_text_encoders_bytes(spec, seed, first_seq):
    shape, keys = spec
    cfg = config(wire_toml(keys), rows=shape[0], cols=shape[1], films=shape[2], rate=200.0)
    counts = counts_for(keys, shape, 6, np.random.default_rng(seed))
    enc = cfg.wire.encoder(cfg.info)
    cycle = enc.cycle(counts)
    rows = np.array([5, 0, 3, 3, 1])
    times = np.arange(rows.size, dtype=np.int64) * 5000 + 987_654_321
    assert cycle.frames(rows, first_seq, times) == enc.frames(counts[rows], first_seq, times)


@settings(max_examples=120, deadline=None)
@given(spec=binary_wires(), seed=st.integers(0, 2**32 - 1), first_seq=st.integers(0, 2**32 - 1))
def test_binary_cycle_frames_are_the_binary_encoders_bytes(spec, seed, first_seq):
    shape, keys = spec
    cfg = config(wire_toml(keys), rows=shape[0], cols=shape[1], films=shape[2], rate=200.0)
    lo, hi = (-128, 127) if keys["value_type"] in ("int8", "uint8") else (-32768, 32767)
    counts = np.random.default_rng(seed).integers(lo, hi + 1, (6, *shape)).astype(np.int16)
    enc = cfg.wire.encoder(cfg.info)
    cycle = enc.cycle(counts)
    assert not isinstance(cycle, ReencodedCycle)
    rows = np.array([5, 0, 3, 3, 1])
    times = np.arange(rows.size, dtype=np.int64) * 5000 + 2**33
    assert cycle.frames(rows, first_seq, times) == enc.frames(counts[rows], first_seq, times)


def _quiet_simulator(info, phantom: str):
    """A simulator without noise: its cycle and its live stream differ only by how they began."""
    import tomllib

    from sim.defaults import device_config
    from sim.forward import TissueSimulator
    from sim.phantoms import parse_phantom, resolve_phantom_path

    doc = tomllib.loads(resolve_phantom_path("liver-with-tumour").read_text())
    if phantom == "relaxing":  # strain stiffening and two relaxation branches: high-passes of their own
        doc.update(stiffening="neo-hookean", prony=[{"g": 0.4, "tau_s": 0.3}, {"g": 0.2, "tau_s": 3.0}])
    films = FilmModel.from_device(device_config(), noise_counts_rms=(0.0, 0.0))
    return TissueSimulator.for_device(parse_phantom(doc), None, info, seed=3, position_mm=(45, 15),
                                      profile=GraspProfile(), films=films)


@pytest.mark.parametrize("phantom", ["liver-with-tumour", "relaxing"])
def test_a_grasp_cycle_is_the_simulators_steady_state(phantom):
    """After many periods the live simulator's frames are the cycle's, to the count (the ADC's rounding)."""
    from sim.defaults import device_info_like

    sim = _quiet_simulator(device_info_like(default_info(6, 4, 1000.0)), phantom)
    cycle = sim.frame_cycle()
    assert cycle is not None and cycle.period == 2800
    live = sim.with_settings().generate(2800 * 12).astype(int)  # a^P = e^-1.4 a period: 12 of them forget
    assert np.abs(live[-2800:] - cycle.counts.astype(int)).max() <= 1
    assert np.abs(cycle.counts).max() > 100  # a grasp, not silence
    gaps = sim.with_settings()
    gaps.generate(2800)
    np.testing.assert_allclose(cycle.jaw_gaps_mm, gaps.last_jaw_gaps_mm())


def test_cycle_frames_depend_only_on_the_seed_and_the_frame_index():
    info = default_info(4, 3, 1000.0)
    cycle = SyntheticGenerator(info, seed=9).frame_cycle()
    again = SyntheticGenerator(info, seed=9).frame_cycle()
    other = SyntheticGenerator(info, seed=10).frame_cycle()
    np.testing.assert_array_equal(cycle.counts, again.counts)
    assert not np.array_equal(cycle.counts, other.counts)
    assert cycle.period >= 2000  # a noise table of 2 s at least: 20 laps of the 10 Hz pattern
    whole = CycleGenerator(cycle).generate(5000)
    chopped = CycleGenerator(cycle)
    parts = [chopped.generate(n) for n in (1, 7, 1999, 2000, 993)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    np.testing.assert_array_equal(whole, cycle.counts[np.arange(5000) % cycle.period])


def test_a_stream_that_does_not_repeat_has_no_cycle():
    info = default_info(4, 3, 1000.0)
    assert tissue_generator("liver-with-tumour", info, profile=GraspProfile.hold_and_vibrate()).frame_cycle() is None
    assert tissue_generator("liver-with-tumour", info, profile=GraspProfile(hold_s=2.0005)).frame_cycle() is None
    assert SyntheticGenerator(default_info(4, 3, 999.0)).frame_cycle() is None  # 99.9 frames a vibration
    started = SyntheticGenerator(info)
    started.generate(1)
    assert started.frame_cycle() is None  # from frame 0 only


def test_a_frame_cycle_checks_its_shape():
    info = default_info(2, 2, 1000.0)
    with pytest.raises(ValueError, match="int16"):
        FrameCycle(info, np.zeros((3, 2, 2, 2), np.int32))
    with pytest.raises(ValueError, match="one per frame"):
        FrameCycle(info, np.zeros((3, 2, 2, 2), np.int16), np.zeros(2))


def test_the_emulator_streams_a_cycle_frame_by_frame_over_a_pty(tmp_path):
    """Frame k on the wire is row k % period of the table, seq and time stamped, whatever the batches."""
    info = default_info(16, 8, 1000.0)
    cycle = SyntheticGenerator(info, seed=4).frame_cycle()
    link = str(tmp_path / "sensor")
    emu = Emulator(link, CycleGenerator(cycle))
    emu.start()
    try:
        fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(fd)
        dec = StreamDecoder()
        blocks = []
        deadline = time.monotonic() + 30
        while sum(len(b) for b in blocks) < 2600 and time.monotonic() < deadline:
            if select.select([fd], [], [], 0.1)[0]:
                blocks += [e for e in dec.feed(os.read(fd, 65536), time.monotonic()) if isinstance(e, FrameBlock)]
        os.close(fd)
    finally:
        emu.stop()
    assert emu.error is None and dec.corrupt == 0 and dec.dropped == 0
    counts = np.concatenate([b.counts for b in blocks])
    times = np.concatenate([b.device_time_us for b in blocks]).astype(np.int64)
    index = np.rint(times / 1000).astype(np.int64)  # the frame index, from the device time
    assert counts.shape[0] >= 2600 and (np.diff(index) == 1).all()
    np.testing.assert_array_equal(counts, cycle.counts[index % cycle.period])


def test_faults_on_a_cycle_leave_every_whole_frame_its_own_row(tmp_path):
    """Bit flips, dropped bytes, garbage and a stall on a cycle's stream: what is corrupt is counted, and every
    frame that arrives whole is still the row of its frame index (the stall's frames sampled, not sent)."""
    from devices.faults import Fault

    info = default_info(8, 4, 1000.0)
    cycle = SyntheticGenerator(info, seed=2).frame_cycle()
    link = str(tmp_path / "sensor")
    faults = [Fault.parse(f) for f in ("bitflip=3@0.3+0.2", "drop=2@0.4+0.25", "garbage=50+0.5", "stall=0.2+0.7")]
    emu = Emulator(link, CycleGenerator(cycle), faults=faults, seed=7)
    emu.start()
    try:
        fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(fd)
        dec = StreamDecoder()
        blocks = []
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            if select.select([fd], [], [], 0.1)[0]:
                blocks += [e for e in dec.feed(os.read(fd, 65536), time.monotonic()) if isinstance(e, FrameBlock)]
        os.close(fd)
    finally:
        emu.stop()
    assert emu.error is None and dec.corrupt > 0  # the faults happened and were counted
    counts = np.concatenate([b.counts for b in blocks])
    index = np.rint(np.concatenate([b.device_time_us for b in blocks]).astype(np.int64) / 1000).astype(np.int64)
    assert (np.diff(index) > 150).any()  # the stall: a gap in device time, frames sampled but not sent
    assert counts.shape[0] > 1500
    np.testing.assert_array_equal(counts, cycle.counts[index % cycle.period])


def test_a_long_text_cycle_is_made_a_few_frames_at_a_time_with_the_same_bytes():
    keys = {"format": "text", "line_ending": "lf", "delimiter": ",", "leading": ["seq", "time_ms"],
            "lines_per_frame": 2, "checksum": "crc16", "frame_marker": "F"}
    cfg = config(wire_toml(keys), rows=3, cols=2, films=2, rate=1000.0)
    counts = np.random.default_rng(1).integers(-3000, 3000, (150, 3, 2, 2)).astype(np.int16)  # chunks of 64
    enc = cfg.wire.encoder(cfg.info)
    rows = np.arange(150)[::-1].copy()
    times = np.arange(150, dtype=np.int64) * 1000
    assert enc.cycle(counts).frames(rows, 7, times) == enc.frames(counts[rows], 7, times)


@pytest.mark.parametrize("make", [lambda counts: V1Cycle(counts), lambda counts: ReencodedCycle(V1Encoder(), counts)])
def test_a_batchs_frames_and_jaws_are_each_packet_whole_in_order(make):
    """The emulator stamps frames straight into its batch, between the JAWs that precede some of them: the
    bytes and unit ends are those of each packet on its own, JAW first where there is one."""
    from devices.emulator import _Batch

    counts = np.random.default_rng(3).integers(-3000, 3000, (12, 4, 3, 2)).astype(np.int16)
    packets = make(counts)
    rows = np.array([5, 6, 7, 8, 9, 10, 11, 0, 1])
    times = np.arange(rows.size, dtype=np.uint64) * 1000 + 77
    encoder = V1Encoder()
    for jaw_frames in ((), (0,), (3,), (8,), (0, 1, 2, 8), tuple(range(rows.size))):
        jaws, seqs, seq, want = {}, [], 40, []
        for i in range(rows.size):
            if i in jaw_frames:
                jaws[i] = encoder.jaw(1000 + i, seq, int(times[i]))
                want.append(jaws[i])
                seq += 1
            seqs.append(seq)
            want.append(encode_frames(counts[rows[i]:rows[i] + 1], seq, times[i:i + 1]))
            seq += 1
        batch = _Batch()
        batch.add(b"HELLO")
        batch.add_frames(packets, rows, seqs if jaws else 40, times, jaws)
        assert bytes(batch.data) == b"HELLO" + b"".join(want)
        assert batch.ends == list(np.cumsum([5] + [len(p) for p in want]))


def test_batches_larger_than_the_pty_go_out_whole_and_in_order_as_the_host_reads(tmp_path):
    """One thread stamps and writes: a batch (20 frames of 1 KB) more than the pty holds (about 12 KB) goes out
    as the host reads, resumed mid-packet, while the next is waited for; after the host pauses 60 ms the
    backlog drains. Every frame arrives once, in order, its table's row, and none is lost (a stream thread
    that wrote only when it queued a batch sent 12 KB of every 20 and lost the rest from its full FIFO)."""
    info = default_info(16, 16, 1000.0)
    cycle = SyntheticGenerator(info, seed=6).frame_cycle()
    link = str(tmp_path / "sensor")
    emu = Emulator(link, CycleGenerator(cycle), send_period_s=0.02)
    emu.start()
    try:
        assert emu._writer is None  # a cycle's stream has one thread
        fd = os.open(link, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(fd)
        dec = StreamDecoder()
        blocks, got, paused = [], 0, False
        start_s = time.monotonic()
        while time.monotonic() - start_s < 2.5:
            if not paused and got > 200_000:  # well after the host is seen (64 KB read)
                time.sleep(0.06)
                paused = True
            if select.select([fd], [], [], 0.1)[0]:
                data = os.read(fd, 65536)
                got += len(data)
                blocks += [e for e in dec.feed(data, time.monotonic()) if isinstance(e, FrameBlock)]
        elapsed_s = time.monotonic() - start_s
        os.close(fd)
    finally:
        emu.stop()
    assert paused and emu.error is None and dec.corrupt == 0 and dec.dropped == 0 and emu.packets_dropped == 0
    counts = np.concatenate([b.counts for b in blocks])
    index = np.rint(np.concatenate([b.device_time_us for b in blocks]).astype(np.int64) / 1000).astype(np.int64)
    assert (np.diff(index) == 1).all() and counts.shape[0] > 0.8 * elapsed_s * 1000
    np.testing.assert_array_equal(counts, cycle.counts[index % cycle.period])
