"""Wire protocol v1: the documented example, round trips, fuzzing, hostile input."""

import random
import struct
import tracemalloc
import zlib

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.protocol import (
    KIND_FRAME,
    KIND_HELLO,
    KIND_JAW,
    MAX_ENCODED_BYTES,
    MAX_PACKET_BYTES,
    ProtocolError,
    StreamDecoder,
    decode_packet,
    encode_frame,
    encode_frames,
    encode_hello,
    encode_jaw,
    encode_packet,
    encode_status,
    hello_payload,
    parse_hello,
)
from devices.types import DeviceInfo, FrameBlock, StatusMessage

# The worked example of docs/protocol.md, byte for byte.
DOC_HELLO = bytes.fromhex(
    "05 50 54 01 01 01 01 01 01 01 01 01 01 01 01 01 02 1c 04 02 02 02 01 01 03 7a 44 01 03 80 39"
    " 01 01 02 39 01 0f 20 40 07 50 54 2d 64 65 6d 6f 26 72 90 95 00"
)
DOC_FRAME = bytes.fromhex(
    "06 50 54 01 02 01 01 01 03 e8 03 01 01 01 01 01 02 10 02 78 03 dd ff 01 05 e8 03 ff ff 04 01"
    " ff 7f 06 80 1d f4 a4 dc 00"
)
DOC_STATUS = bytes.fromhex(
    "06 50 54 01 03 02 01 01 03 dc 05 01 01 01 01 01 02 0c 02 01 0f 6f 76 65 72 2d 72 61 6e 67 65"
    " a1 48 ae 33 00"
)
DOC_JAW = bytes.fromhex("06 50 54 01 04 03 01 01 03 d0 07 01 01 01 01 01 02 04 03 b2 0c 01 05 42 77 1e fc 00")
DOC_INFO = DeviceInfo(2, 2, 1000.0, (2**-12, 2**-13), 2.5, "PT-demo")
DOC_COUNTS = np.array([[[120, -35], [0, 1000]], [[-1, 256], [32767, -32768]]], dtype=np.int16)


def test_worked_example_decodes_to_documented_fields():
    dec = StreamDecoder(synced=True)
    events = dec.feed(DOC_HELLO + DOC_FRAME + DOC_STATUS, host_time_s=12.5)
    assert [type(e) for e in events] == [DeviceInfo, FrameBlock, StatusMessage]
    info, block, status = events
    assert info == DOC_INFO
    assert info.rows == 2 and info.cols == 2 and info.sample_rate_hz == 1000.0
    assert info.volts_per_count == (0.000244140625, 0.0001220703125)
    assert info.pitch_mm == 2.5 and info.device_id == "PT-demo"
    assert block.counts.shape == (1, 2, 2, 2)
    np.testing.assert_array_equal(block.counts[0], DOC_COUNTS)
    assert block.counts[0, 1, 1, 0] == 32767  # row 1, col 1, channel 0 (rigid film)
    assert block.seq.tolist() == [1] and block.device_time_us.tolist() == [1000]
    assert block.host_time_s.tolist() == [12.5]
    assert (status.code, status.text, status.device_time_us) == (1, "over-range", 1500)
    assert (dec.packets, dec.corrupt, dec.dropped, dec.frames) == (3, 0, 0, 1)


def test_worked_example_is_what_the_encoder_writes():
    assert encode_hello(DOC_INFO, 0, 0) == DOC_HELLO
    assert encode_frame(DOC_COUNTS, 1, 1000) == DOC_FRAME
    assert encode_status(1, "over-range", 2, 1500) == DOC_STATUS
    body = cobs.decode(DOC_FRAME[:-1])
    assert body[:2] == b"PT" and body[2] == 1 and body[3] == KIND_FRAME
    assert struct.unpack_from("<IQH", body, 4) == (1, 1000, 16)
    assert struct.unpack_from("<I", body, len(body) - 4)[0] == zlib.crc32(body[:-4])


def test_the_jaw_example_is_the_docs_and_the_encoders_and_its_gap_reaches_the_next_frames():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    section = doc[doc.index("### JAW, seq 3"):]
    start = section.index("```\n") + 4
    wire = section[start:section.index("\n```", start)]
    assert bytes.fromhex(wire) == DOC_JAW == encode_jaw(3250, 3, 2000)
    body = cobs.decode(DOC_JAW[:-1])
    assert body[3] == KIND_JAW and struct.unpack_from("<IQH", body, 4) == (3, 2000, 4)
    assert struct.unpack_from("<I", body, 18)[0] == 3250
    assert struct.unpack_from("<I", body, 22)[0] == zlib.crc32(body[:22]) == 0xFC1E7742
    dec = StreamDecoder(synced=True)
    later = encode_frame(DOC_COUNTS, 4, 3000)
    events = dec.feed(DOC_HELLO + DOC_FRAME + DOC_JAW + later + encode_frame(DOC_COUNTS, 5, 4000), 1.0)
    assert [type(e) for e in events] == [DeviceInfo, FrameBlock]
    block = events[1]
    assert block.seq.tolist() == [1, 4, 5]
    assert np.isnan(block.jaw_gap_mm[0]) and block.jaw_gap_mm[1:].tolist() == [3.25, 3.25]  # from the JAW on
    assert (dec.packets, dec.corrupt, dec.dropped) == (5, 0, 1)  # seq 2 (the STATUS) was not sent
    # a frame block wholly before any JAW carries none; a new device's gap is unknown until its own
    fresh = StreamDecoder(synced=True)
    assert fresh.feed(DOC_HELLO + DOC_FRAME, 0.0)[1].jaw_gap_mm is None
    other = DeviceInfo(2, 2, 500.0, (2**-12, 2**-13), 2.5, "PT-other")
    events = dec.feed(encode_hello(other, 6, 4000) + encode_frame(DOC_COUNTS, 7, 5000), 2.0)
    assert events[0] == other and events[1].jaw_gap_mm is None


@pytest.mark.parametrize("payload, needle", [(b"\x01\x02", "JAW payload of 2 bytes"),
                                             (struct.pack("<I", 100_001), "above 100000")])
def test_a_bad_jaw_is_corrupt_and_the_gap_is_kept(payload, needle):
    dec = StreamDecoder(synced=True)
    dec.feed(DOC_HELLO + DOC_JAW, 0.0)
    events = dec.feed(encode_packet(KIND_JAW, 4, 2500, payload) + encode_frame(DOC_COUNTS, 5, 3000), 1.0)
    assert dec.corrupt == 1 and needle in dec.last_error
    assert events[0].jaw_gap_mm.tolist() == [3.25]
    with pytest.raises(ProtocolError):
        encode_jaw(100_001, 0, 0)


def f32(lo, hi, exclude_min=False):
    return st.floats(lo, hi, width=32, exclude_min=exclude_min)


@st.composite
def infos(draw):
    return DeviceInfo(
        draw(st.integers(1, 64)),
        draw(st.integers(1, 64)),
        draw(f32(1, 10000)),
        (draw(f32(0, 1e3, exclude_min=True)), draw(f32(0, 1e3, exclude_min=True))),
        draw(f32(0, 100, exclude_min=True)),
        draw(st.text(max_size=16)),
    )


@settings(max_examples=60, deadline=None)
@given(info=infos(), seq=st.integers(0, 2**32 - 1), t=st.integers(0, 2**64 - 1), data=st.data())
def test_round_trip(info, seq, t, data):
    n = data.draw(st.integers(1, 3))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    counts = rng.integers(-32768, 32767, size=(n, info.rows, info.cols, 2), endpoint=True, dtype=np.int16)
    times = np.arange(n, dtype=np.uint64) + np.uint64(min(t, 2**64 - 4))
    stream = encode_hello(info, seq, t) + encode_frames(counts, seq + 1, times)
    dec = StreamDecoder(synced=True)
    events = dec.feed(stream, 1.0)
    assert events[0] == info
    block = events[1]
    np.testing.assert_array_equal(block.counts, counts)
    assert block.seq.tolist() == [(seq + 1 + i) % 2**32 for i in range(n)]
    assert block.device_time_us.tolist() == times.tolist()
    assert dec.corrupt == 0 and dec.dropped == 0


@settings(max_examples=40, deadline=None)
@given(code=st.integers(0, 65535), text=st.text(max_size=50).filter(lambda s: len(s.encode()) <= 200))
def test_status_round_trip(code, text):
    events = StreamDecoder(synced=True).feed(encode_status(code, text, 7, 9), 0.0)
    assert events == [StatusMessage(code, text, 9, 0.0)]


def test_chunking_does_not_change_the_result():
    info = DeviceInfo(4, 3, 500.0, (1e-3, 1e-3), 2.0, "x")
    rng = np.random.default_rng(1)
    counts = rng.integers(-3000, 3000, size=(50, 4, 3, 2), dtype=np.int16)
    stream = b"junk" + b"\x00" + encode_hello(info, 0, 0) + encode_frames(counts, 1, np.arange(50) * 2000)
    whole = StreamDecoder().feed(stream, 0.0)
    dec = StreamDecoder()
    pieces = []
    i = 0
    while i < len(stream):
        step = int(rng.integers(1, 200))
        pieces += dec.feed(stream[i:i + step], 0.0)
        i += step
    blocks = [e for e in pieces if isinstance(e, FrameBlock)]
    got = FrameBlock.concatenate(blocks)
    np.testing.assert_array_equal(got.counts, whole[1].counts)
    np.testing.assert_array_equal(got.seq, np.arange(1, 51))
    assert dec.corrupt == 0 and dec.dropped == 0


def test_bytes_before_first_delimiter_are_discarded_not_counted():
    info = DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0)
    stream = encode_hello(info, 0, 0)
    dec = StreamDecoder()
    # joining mid-packet: the tail of a packet, then a whole one
    events = dec.feed(stream[5:] + stream, 0.0)
    assert events == [info] and dec.corrupt == 0


def test_frames_before_hello_are_skipped_and_counted_apart_from_losses():
    info = DeviceInfo(2, 2, 100.0, (1.0, 1.0), 1.0)
    counts = np.zeros((3, 2, 2, 2), np.int16)
    dec = StreamDecoder(synced=True)
    events = dec.feed(encode_frames(counts, 0, [0, 1, 2]) + encode_hello(info, 3, 3) + encode_frame(counts[0], 4, 4), 0.0)
    assert events[0] == info and len(events[1]) == 1 and events[1].seq.tolist() == [4]
    assert dec.skipped_before_hello == 3 and dec.dropped == 0 and dec.corrupt == 0


def test_seq_gap_counts_dropped_and_wraps():
    info = DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0)
    z = np.zeros((1, 1, 2), np.int16)
    dec = StreamDecoder(synced=True)
    stream = encode_hello(info, 2**32 - 2, 0) + encode_frame(z, 2**32 - 1, 1) + encode_frame(z, 0, 2)
    stream += encode_frame(z, 4, 3)  # seq 1, 2, 3 missing
    blocks = [e for e in dec.feed(stream, 0.0) if isinstance(e, FrameBlock)]
    assert blocks[0].seq.tolist() == [2**32 - 1, 0, 4]
    assert dec.dropped == 3


def test_new_shape_hello_starts_a_new_stream():
    a = DeviceInfo(2, 2, 100.0, (1.0, 1.0), 1.0)
    b = DeviceInfo(3, 1, 100.0, (1.0, 1.0), 1.0)
    za, zb = np.zeros((2, 2, 2), np.int16), np.ones((3, 1, 2), np.int16)
    stream = (encode_hello(a, 0, 0) + encode_frame(za, 1, 1) + encode_hello(a, 2, 2) + encode_frame(za, 3, 3)
              + encode_hello(b, 4, 4) + encode_frame(zb, 5, 5) + encode_frame(za, 6, 6))
    dec = StreamDecoder(synced=True)
    events = dec.feed(stream, 0.0)
    kinds = [type(e).__name__ for e in events]
    assert kinds == ["DeviceInfo", "FrameBlock", "DeviceInfo", "FrameBlock"]
    assert events[1].info == a and len(events[1]) == 2  # repeated identical HELLO does not split
    assert events[3].info == b and len(events[3]) == 1
    assert dec.corrupt == 1  # the old-shape frame after the new HELLO


def _corrupt(packet: bytes, rng: random.Random) -> bytes:
    """Damage one encoded packet (delimiter included) by a bit flip, a dropped byte or inserted garbage."""
    kind = rng.randrange(3)
    b = bytearray(packet)
    if kind == 0:
        i = rng.randrange(len(b) - 1)
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:
        del b[rng.randrange(len(b) - 1)]
    else:
        i = rng.randrange(len(b) - 1)
        b[i:i] = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 40)))
    return bytes(b)


@pytest.mark.parametrize("seed", range(4))
def test_fuzz_corrupted_stream(seed):
    """Every intact packet accepted, every damaged one rejected and counted, nothing escapes."""
    rng = random.Random(seed)
    nprng = np.random.default_rng(seed)
    info = DeviceInfo(16, 8, 1000.0, (1e-4, 1e-4), 2.0, "fuzz")
    chunks, intact_frames = [encode_hello(info, 0, 0)], []
    damaged = bad_runs = 0
    n_packets = 3000
    for seq in range(1, n_packets + 1):
        r = rng.random()
        frame = None
        if r < 0.05:
            pkt = encode_status(rng.randrange(4), "s", seq, seq)
        elif r < 0.08:
            pkt = encode_hello(info, seq, seq)
        else:
            frame = nprng.integers(-32768, 32767, size=(16, 8, 2), dtype=np.int16)
            pkt = encode_frame(frame, seq, seq * 1000)
        if seq < n_packets and rng.random() < 0.1:
            bad = _corrupt(pkt, rng)
            if rng.random() < 0.1:  # sometimes a garbage burst (zeros included) follows
                bad += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) + b"\x00"
            chunks.append(bad)
            damaged += 1
            bad_runs += sum(1 for run in bad.split(b"\x00") if run)
        else:
            chunks.append(pkt)
            if frame is not None:
                intact_frames.append((seq, frame))
    stream = b"".join(chunks)
    dec = StreamDecoder(synced=True)
    blocks = []
    i = 0
    while i < len(stream):
        step = rng.randrange(1, 5000)
        blocks += [e for e in dec.feed(stream[i:i + step], 0.0) if isinstance(e, FrameBlock)]
        i += step
    got = FrameBlock.concatenate(blocks)
    assert got.seq.tolist() == [s for s, _ in intact_frames]
    np.testing.assert_array_equal(got.counts, np.stack([f for _, f in intact_frames]))
    assert dec.corrupt == bad_runs
    assert dec.dropped == damaged  # every damaged packet leaves a gap of one in seq
    assert dec.packets == n_packets + 1 - damaged


def test_fuzz_each_damaged_packet_is_rejected_and_the_next_accepted():
    """Damage exactly one packet between intact ones: it is rejected, the next one survives."""
    rng = random.Random(7)
    info = DeviceInfo(16, 8, 1000.0, (1e-4, 1e-4), 2.0)
    z = np.arange(256, dtype=np.int16).reshape(16, 8, 2)
    for trial in range(400):
        dec = StreamDecoder(synced=True)
        dec.feed(encode_hello(info, 0, 0), 0.0)
        bad = _corrupt(encode_frame(z, 1, 1), rng)
        events = dec.feed(bad + encode_frame(z, 2, 2), 0.0)
        blocks = [e for e in events if isinstance(e, FrameBlock)]
        assert [b.seq.tolist() for b in blocks] == [[2]], trial
        assert dec.corrupt >= 1 and dec.dropped == 1


def _hostile_runs():
    def raw(body: bytes) -> bytes:
        return cobs.encode(body) + b"\x00"

    def packet(kind, payload, payload_len=None):
        n = len(payload) if payload_len is None else payload_len
        body = struct.pack("<2sBBIQH", b"PT", 1, kind, 1, 0, n) + payload
        return raw(body + struct.pack("<I", zlib.crc32(body)))

    huge_hello = bytearray(hello_payload(DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0)))
    huge_hello[0] = huge_hello[1] = 255
    frame_no_hello = encode_frame(np.zeros((64, 64, 2), np.int16), 0, 0)
    return {
        "shape 255x255": packet(KIND_HELLO, bytes(huge_hello)),
        "payload_len over the limit": packet(KIND_FRAME, b"\x01" * 10, payload_len=65535),
        "frame before any HELLO": frame_no_hello,
        "truncated packet": frame_no_hello[: len(frame_no_hello) // 2] + b"\x00",
        "run without a delimiter, 1 MB": b"\x01" * 1_000_000 + b"\x00",
        "oversize packet": raw(b"PT" + b"\x01" * (MAX_PACKET_BYTES + 100)),
    }


@pytest.mark.parametrize("name", list(_hostile_runs()))
def test_hostile_input_rejected_without_large_allocation(name):
    data = _hostile_runs()[name]
    dec = StreamDecoder(synced=True)
    tracemalloc.start()
    try:
        events = dec.feed(data, 0.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert not any(isinstance(e, FrameBlock) for e in events)
    assert dec.corrupt + dec.dropped + dec.skipped_before_hello == 1
    # one encoded run and its decoded body at most, whatever the header claims
    assert peak < MAX_ENCODED_BYTES + MAX_PACKET_BYTES + 4096, f"{name}: peak {peak} bytes"


def test_long_run_fed_in_pieces_is_not_buffered():
    dec = StreamDecoder(synced=True)
    piece = b"\x07" * 4096
    tracemalloc.start()
    try:
        for _ in range(200):
            dec.feed(piece, 0.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < MAX_ENCODED_BYTES + 4096
    assert dec.corrupt == 1
    info = DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0)
    assert dec.feed(b"\x00" + encode_hello(info, 0, 0), 0.0) == [info]  # resyncs on the next packet
    assert dec.corrupt == 1


def test_overlong_run_split_across_two_chunks_is_discarded_and_the_next_packet_kept():
    info = DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0)
    dec = StreamDecoder(synced=True)
    assert dec.feed(b"\x05" * 10000, 0.0) == []
    assert dec.feed(b"\x05" * 10000 + b"\x00" + encode_hello(info, 0, 0), 0.0) == [info]
    assert dec.corrupt == 1


@pytest.mark.parametrize("bad, needle", [
    (b"", "outside"),
    (b"\x03\x01\x02", "outside"),
    (b"\x05\x01\x02\x03", "COBS"),
])
def test_decode_packet_errors_name_the_problem(bad, needle):
    with pytest.raises(ProtocolError, match=needle):
        decode_packet(bad)


def test_bad_crc_magic_version_rejected():
    good = cobs.decode(encode_packet(KIND_FRAME, 0, 0, b"\x00\x00\x00\x00")[:-1])
    for i, needle in ((0, "magic"), (2, "version"), (3, "kind")):
        body = bytearray(good[:-4])
        body[i] = 9
        body += struct.pack("<I", zlib.crc32(body))
        with pytest.raises(ProtocolError, match=needle):
            decode_packet(cobs.encode(bytes(body)))
    body = bytearray(good)
    body[-1] ^= 1
    with pytest.raises(ProtocolError, match="CRC"):
        decode_packet(cobs.encode(bytes(body)))


def test_parse_hello_rejects_out_of_range_fields():
    ok = hello_payload(DeviceInfo(1, 1, 100.0, (1.0, 1.0), 1.0, "ab"))
    assert parse_hello(ok).device_id == "ab"
    for i, value, needle in ((0, 0, "shape"), (2, 3, "channels"), (3, 1, "flags")):
        bad = bytearray(ok)
        bad[i] = value
        with pytest.raises(ProtocolError, match=needle):
            parse_hello(bytes(bad))
    with pytest.raises(ProtocolError, match="sample_rate"):
        parse_hello(ok[:4] + struct.pack("<f", 20000.0) + ok[8:])
    with pytest.raises(ProtocolError, match="id_len"):
        parse_hello(ok[:-1])


def test_max_encoded_bound_is_tight():
    assert len(encode_packet(KIND_FRAME, 0, 0, b"\x01" * 16384)) - 1 == MAX_ENCODED_BYTES


@settings(max_examples=200, deadline=None)
@given(garbage=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 4000), max_size=8),
       zeros=st.floats(0, 1))
def test_arbitrary_bytes_never_raise_and_the_next_packet_is_kept(garbage, cuts, zeros):
    rng = random.Random(len(garbage))
    garbage = bytes(0 if rng.random() < zeros * 0.05 else b for b in garbage)
    info = DeviceInfo(2, 1, 100.0, (1.0, 1.0), 1.0, "after garbage")
    frame = np.array([[[1, 2]], [[3, 4]]], np.int16)
    data = garbage + b"\x00" + encode_hello(info, 7, 0) + encode_frame(frame, 8, 1)
    dec = StreamDecoder()
    bounds = sorted({0, len(data), *[c for c in cuts if c <= len(data)]})
    events = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        events += dec.feed(data[a:b], 0.0)
        assert len(dec._pending) <= MAX_ENCODED_BYTES
    assert all(isinstance(e, (DeviceInfo, FrameBlock, StatusMessage)) for e in events)
    assert dec.info == info
    assert isinstance(events[-1], FrameBlock) and events[-1].seq.tolist() == [8]
    np.testing.assert_array_equal(events[-1].counts[0], frame)
