"""Per-frame LSL time stamps in logs (format 2), and format 1 logs written before them.

Read back by Palpate and by an independent client: the generic ROS 1 decoder of
``mcap-ros1-support``, which knows nothing of Palpate and decodes each message
from the schema text stored in the file.
"""

from __future__ import annotations

import dataclasses
import json
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros1.decoder import DecoderFactory

from devices.errors import FileFormatError
from devices.log import (
    FRAME_SCHEMA,
    FRAME_SCHEMA_V1,
    FRAME_SCHEMA_V2,
    decode_frames,
    encode_frames,
    open_recording,
)
from devices.log.format import device_metadata
from devices.log.repair import repair_log
from tests.recording_util import INFO, synthetic_block, write_log


def with_lsl_times(block):
    """``block`` with LSL stamps unlike any other time it has (not derivable from them)."""
    rng = np.random.default_rng(5)
    lsl = 81234.5 + np.cumsum(rng.uniform(0.0005, 0.0015, len(block)))
    return dataclasses.replace(block, lsl_time_s=lsl)


def ros1_decoded(path):
    """Every frame message of ``path`` decoded by mcap-ros1-support from the file's schema text."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        return [(schema.data.decode(), m) for schema, _c, _msg, m in
                reader.iter_decoded_messages(topics=["/palpate/frames"])]


def test_lsl_times_round_trip_and_an_independent_decoder_reads_them(tmp_path):
    block = with_lsl_times(synthetic_block(2500, seed=3, gap_at=900, gap_frames=4))
    path = tmp_path / "lsl.mcap"
    write_log(path, block, chop=33)
    with open_recording(path) as rec:
        assert rec.integrity().intact and rec.recording_meta["format_version"] == "3"
        got = rec.read()
        parts = [b.lsl_time_s for b, _t in rec.blocks()]
    assert np.array_equal(got.lsl_time_s, block.lsl_time_s)  # bit for bit
    assert np.array_equal(np.concatenate(parts), block.lsl_time_s)
    assert np.array_equal(got.device_time_us, block.device_time_us)
    assert np.array_equal(got.host_time_s, block.host_time_s)
    decoded = ros1_decoded(path)
    assert all(text == FRAME_SCHEMA for text, _m in decoded)
    assert np.array_equal(np.concatenate([np.asarray(m.lsl_time_s) for _t, m in decoded]), block.lsl_time_s)
    counts = np.concatenate([np.asarray(m.counts, np.int16).reshape(-1, *INFO.shape) for _t, m in decoded])
    assert np.array_equal(counts, block.counts)


def test_a_source_without_lsl_times_writes_none(tmp_path):
    block = synthetic_block(300, seed=4)
    path = tmp_path / "plain.mcap"
    write_log(path, block)
    with open_recording(path) as rec:
        assert rec.read().lsl_time_s is None
    assert all(len(m.lsl_time_s) == 0 for _t, m in ros1_decoded(path))


def encode_v1(block) -> bytes:
    """A format 1 frame message, by hand from docs/recording.md (no Palpate encoder)."""
    n = len(block)
    r, c, ch = block.info.shape
    return b"".join((struct.pack("<HHHI", r, c, ch, n), block.seq.astype("<u4").tobytes(),
                     struct.pack("<I", n), block.device_time_us.astype("<u8").tobytes(),
                     struct.pack("<I", n), block.host_time_s.astype("<f8").tobytes(),
                     struct.pack("<I", n * r * c * ch), block.counts.astype("<i2").tobytes()))


def format1_log(path, block, per_message=20, finish=True):
    """A log as Palpate wrote them before format 2, written with the mcap library alone."""
    f = open(path, "wb")  # noqa: SIM115 - left open (not finished) for a torn log
    w = Writer(f, compression=CompressionType.NONE, chunk_size=16 * 1024)
    w.start(profile="", library="palpate 0.1.0")
    frames = w.register_channel("/palpate/frames", "ros1",
                                w.register_schema("palpate/FrameChunk", "ros1msg", FRAME_SCHEMA_V1.encode()))
    events = w.register_channel("/palpate/events", "json", w.register_schema("palpate/Event", "jsonschema", b"{}"))
    w.add_metadata("palpate.recording", {"format": "palpate-recording", "format_version": "1"})
    w.add_metadata("palpate.device", device_metadata(block.info))
    t0 = 1_700_000_000_000_000_000
    for a in range(0, len(block), per_message):
        t = t0 + a * 1_000_000
        w.add_message(frames, t, encode_v1(block.slice(a, min(a + per_message, len(block)))), t, sequence=a)
    w.add_message(events, t0, b'{"kind": "marker", "text": "m"}', t0)
    if finish:
        w.finish()
    f.close()


def test_format1_logs_still_read(tmp_path):
    block = synthetic_block(1000, seed=6)
    path = tmp_path / "v1.mcap"
    format1_log(path, block)
    with open_recording(path) as rec:
        check = rec.integrity()
        got = rec.read()
    assert check.intact and check.frames == 1000 and check.lost_frames == 0
    assert np.array_equal(got.counts, block.counts) and got.lsl_time_s is None
    decoded = ros1_decoded(path)
    assert all(not hasattr(m, "lsl_time_s") for _t, m in decoded)


def test_repairing_a_torn_format1_log_keeps_the_format_its_messages_are_in(tmp_path):
    """The first chunk (which holds the channel records) damaged and the file torn: repair
    must describe the frames it copies with format 1's schema, or MCAP clients misread them."""
    block = synthetic_block(3000, seed=7)
    path = tmp_path / "torn.mcap"
    format1_log(path, block, finish=False)
    data = bytearray(path.read_bytes())
    off = 8  # after the magic: walk the records to the first chunk (opcode 6)
    while data[off] != 0x06:
        off += 9 + struct.unpack_from("<Q", data, off + 1)[0]
    data[off + 200:off + 216] = bytes(16)  # in its schema record
    path.write_bytes(bytes(data))
    fixed = tmp_path / "fixed.mcap"
    with open_recording(path) as rec:
        check = rec.integrity()
        assert not check.intact and check.frames < 3000
        repair_log(rec, fixed)
    decoded = ros1_decoded(fixed)
    assert decoded and all(text == FRAME_SCHEMA_V1 for text, _m in decoded)
    counts = np.concatenate([np.asarray(m.counts, np.int16).reshape(-1, *INFO.shape) for _t, m in decoded])
    assert len(counts) == check.frames
    assert np.array_equal(counts, block.counts[-len(counts):])


def test_a_frame_message_with_a_wrong_number_of_lsl_times_is_refused():
    block = with_lsl_times(synthetic_block(5, seed=8))
    data = bytearray(encode_frames(block))
    assert np.array_equal(decode_frames(bytes(data), INFO).lsl_time_s, block.lsl_time_s)
    at = len(data) - 4 - 4 - 8 * 5  # before the LSL times (then the jaw gaps' count, 0 here)
    data[at:at + 4] = struct.pack("<I", 3)
    with pytest.raises(FileFormatError, match="3 LSL time stamps for 5 frames"):
        decode_frames(bytes(data), INFO)


def test_jaw_gaps_travel_in_the_frame_messages_to_the_micrometre(tmp_path):
    """Format 3: each frame's jaw gap in its message (int32 um, -1 unknown), no jaw events: a
    continuously moving jaw at 1 kHz wrote an event per frame, about 1.5 GB of decoded events per
    hour that every reader kept."""
    block = synthetic_block(2000, seed=9)
    gaps = 3.0 + 2.0 * np.sin(np.arange(2000) / 50.0)
    gaps[:7] = np.nan  # before the device's first JAW
    block = dataclasses.replace(block, jaw_gap_mm=gaps)
    path = tmp_path / "jaw3.mcap"
    write_log(path, block, chop=33)
    with open_recording(path) as rec:
        assert rec.format_version == 3 and rec.gaps_in_frames
        got = rec.read()
        assert not [e for e in rec.events if e.kind == "jaw"]
        t, g = rec.jaw_track
    assert np.isnan(got.jaw_gap_mm[:7]).all()
    np.testing.assert_array_equal(np.round(got.jaw_gap_mm[7:] * 1000), np.round(gaps[7:] * 1000))
    assert len(g) == 1993 and t[0] == pytest.approx(0.007)
    decoded = ros1_decoded(path)  # an independent decoder reads the new field from the schema text
    um = np.concatenate([np.asarray(m.jaw_gap_um) for _t, m in decoded])
    assert um[0] == -1 and np.array_equal(um[7:], np.round(gaps[7:] * 1000).astype(int))


def test_format2_logs_keep_their_jaw_events(tmp_path):
    """A log written before format 3: its jaw gap is in jaw events, and still reaches the frames."""
    block = synthetic_block(500, seed=10)
    path = tmp_path / "v2.mcap"
    f = open(path, "wb")  # noqa: SIM115
    w = Writer(f, compression=CompressionType.NONE, chunk_size=16 * 1024)
    w.start(profile="", library="palpate 0.1.0")
    frames = w.register_channel("/palpate/frames", "ros1",
                                w.register_schema("palpate/FrameChunk", "ros1msg", FRAME_SCHEMA_V2.encode()))
    events = w.register_channel("/palpate/events", "json", w.register_schema("palpate/Event", "jsonschema", b"{}"))
    w.add_metadata("palpate.recording", {"format": "palpate-recording", "format_version": "2"})
    w.add_metadata("palpate.device", device_metadata(block.info))
    t0 = 1_700_000_000_000_000_000
    for a in range(0, 500, 50):
        t = t0 + a * 1_000_000
        w.add_message(frames, t, encode_frames(block.slice(a, a + 50))[:-4], t, sequence=a)  # no jaw count
        gap_um = 2000 + a
        w.add_message(events, t, json.dumps({"kind": "jaw", "text": "", "time_s": a / 1000,
                                             "gap_um": gap_um}).encode(), t)
    w.finish()
    f.close()
    with open_recording(path) as rec:
        assert not rec.gaps_in_frames
        got = rec.read()
    assert np.array_equal(got.counts, block.counts)
    np.testing.assert_allclose(got.jaw_gap_mm, (2000 + (np.arange(500) // 50) * 50) / 1000.0)
