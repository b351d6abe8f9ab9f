"""Integrity of logs, counted to the frame: damage anywhere, torn files, and independent writers.

Every case writes a real log, damages the real bytes, and checks that the
frames read are exactly the ones written at their places and that
``frames + lost_frames`` is what was written.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from devices.errors import FileFormatError
from devices.log import FRAME_SCHEMA, encode_frames, open_recording
from devices.log.format import device_metadata
from devices.log.repair import repair_log
from tests.recording_util import INFO, synthetic_block, write_log

N = 5000


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """5000 frames in about 40 chunks (random counts do not compress), 37 frames per write."""
    path = tmp_path_factory.mktemp("integrity") / "clean.mcap"
    block = synthetic_block(N, seed=7)
    write_log(path, block, chop=37, chunk_size=64 * 1024)
    return path, block


def chunk_offsets(path):
    with open(path, "rb") as f:
        return sorted((c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)


def damaged_copy(src, dst, positions, xor=0xFF):
    data = bytearray(src.read_bytes())
    for p in positions:
        data[p] ^= xor
    dst.write_bytes(bytes(data))
    return dst



def assert_read_frames_are_the_written_ones(rec, block):
    got = rec.read()
    if got is None:
        return 0
    idx = got.seq.astype(np.int64)  # the synthetic frames' seq is their index
    assert np.array_equal(got.counts, block.counts[idx])
    assert np.all(np.diff(idx) > 0)
    return len(got)


def test_a_clean_log_is_intact_with_one_crc_pass(log):
    path, block = log
    with open_recording(path) as rec:
        check = rec.integrity()
        assert check.intact and check.closed and check.frames == N and check.lost_frames == 0
        assert rec._checks is None  # the data-section CRC said so: no chunk was decoded
        assert_read_frames_are_the_written_ones(rec, block)


@pytest.mark.parametrize("which", [[20], [3, 17, 31], [0], [-1]])
def test_flipped_bytes_in_chunks_are_counted_to_the_frame(log, tmp_path, which):
    path, block = log
    chunks = chunk_offsets(path)
    bad = damaged_copy(path, tmp_path / "bad.mcap",
                       [chunks[k][0] + chunks[k][1] // 2 + j for k in which for j in range(16)])
    with open_recording(bad) as rec:
        check = rec.integrity()
        assert not check.intact and check.closed and check.damaged_chunks == len(which)
        assert check.lost_frames_exact and check.written_frames == N
        read = assert_read_frames_are_the_written_ones(rec, block)
        assert check.frames == read == rec.frames and read + check.lost_frames == N
        assert 0 < check.lost_frames < N and len(check.losses) == len(which)
        # each loss is placed where its frames were
        got = rec.read()
        missing = np.setdiff1d(np.arange(N), got.seq.astype(np.int64))
        for loss in check.losses:
            assert any(abs(loss.time_s - m / 1000.0) < 0.002 for m in missing)


def test_a_damaged_chunk_header_and_a_damaged_summary_still_count_every_frame(log, tmp_path):
    path, block = log
    off, _length = chunk_offsets(path)[10]
    bad = damaged_copy(path, tmp_path / "len.mcap", [off + 3])  # the chunk's record length
    with open_recording(bad) as rec:
        check = rec.integrity()
        assert not check.intact and check.damaged_chunks == 1 and check.lost_frames_exact
        assert check.frames + check.lost_frames == N
        assert_read_frames_are_the_written_ones(rec, block)
    size = path.stat().st_size
    bad = damaged_copy(path, tmp_path / "summary.mcap", [size - 200])  # inside the summary section
    with open_recording(bad) as rec:
        check = rec.integrity()
        assert not check.intact and check.frames == N and check.lost_frames == 0
        assert any("summary" in p for p in check.problems)
        assert_read_frames_are_the_written_ones(rec, block)


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.77, 0.999])
def test_a_torn_log_reads_its_whole_prefix_and_says_what_cannot_be_known(log, tmp_path, fraction):
    path, block = log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with open_recording(cut) as rec:
        check = rec.integrity()
        assert not check.intact
        read = assert_read_frames_are_the_written_ones(rec, block)
        assert rec.read().seq[0] == 0 and rec.read().seq[-1] == read - 1  # a whole prefix
        if check.closed:  # cut inside the summary: every frame is there, the index was rebuilt
            assert read == N and check.lost_frames == 0 and check.lost_frames_exact
            assert any("cut short after its data section" in p for p in check.problems)
        else:
            assert check.unknown and check.lost_bytes > 0 and not check.lost_frames_exact
            assert read + check.lost_frames <= N  # at least this many lost, never more than were


def test_a_torn_log_with_a_damaged_chunk_inside_counts_that_chunk_exactly(log, tmp_path):
    path, block = log
    chunks = chunk_offsets(path)
    data = bytearray(path.read_bytes())
    off, length = chunks[5]
    data[off + length // 2] ^= 0x55
    data[off + 3] ^= 0x01  # its length too: the scan must find the next record by itself
    cut = tmp_path / "torn-damaged.mcap"
    cut.write_bytes(bytes(data[: chunks[20][0] + 100]))
    with open_recording(cut) as rec:
        check = rec.integrity()
        read = assert_read_frames_are_the_written_ones(rec, block)
        middle = [x for x in check.losses if x.exact]
        assert len(middle) == 1
        got = rec.read().seq.astype(np.int64)
        assert middle[0].frames == int(np.diff(got).max()) - 1  # exactly the hole
        assert read + sum(x.frames for x in check.losses) <= N


def independent_log(path, frames_per_message=1, chunked=True, compression=CompressionType.LZ4,
                    sequences=True):
    """A log written with the mcap library alone, from docs/recording.md (no Palpate writer)."""
    block = synthetic_block(3000, seed=11)
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, use_chunking=chunked, chunk_size=32 * 1024)
        w.start(profile="", library="an independent writer")
        ev_schema = w.register_schema("palpate/Event", "jsonschema", b"{}")
        events = w.register_channel("/palpate/events", "json", ev_schema)  # events first: id 1
        fr_schema = w.register_schema("palpate/FrameChunk", "ros1msg", FRAME_SCHEMA.encode())
        frames = w.register_channel("/palpate/frames", "ros1", fr_schema)
        w.add_metadata("palpate.recording", {"format": "palpate-recording", "format_version": "2"})
        w.add_metadata("palpate.device", device_metadata(INFO))
        t0 = 1_700_000_000_000_000_000
        for a in range(0, len(block), frames_per_message):
            part = block.slice(a, min(a + frames_per_message, len(block)))
            t = t0 + a * 1_000_000
            w.add_message(frames, t, encode_frames(part), t, sequence=a if sequences else 0)
            if a % 1000 == 0:
                w.add_message(events, t, json.dumps({"kind": "marker", "text": f"m{a}"}).encode(), t)
        w.finish()
    return block


@pytest.mark.parametrize("kw", [{}, {"chunked": False}, {"frames_per_message": 50,
                                                          "compression": CompressionType.NONE}])
def test_logs_of_an_independent_writer_read_whole(tmp_path, kw):
    path = tmp_path / "indep.mcap"
    block = independent_log(path, **kw)
    with open_recording(path) as rec:
        check = rec.integrity()
        assert check.intact and check.frames == 3000 and rec.frames == 3000
        assert check.written_frames is None  # no palpate.summary: counted from the chunks
        got = rec.read()
        assert np.array_equal(got.counts, block.counts) and np.array_equal(got.seq, block.seq)
        assert [e.text for e in rec.events] == ["m0", "m1000", "m2000"]
        assert rec.duration_s == pytest.approx(3.0)


def test_an_independent_log_damaged_counts_by_its_sequences_or_estimates(tmp_path):
    for sequences in (True, False):
        path = tmp_path / f"indep-{sequences}.mcap"
        block = independent_log(path, frames_per_message=10, sequences=sequences)
        chunks = chunk_offsets(path)
        bad = damaged_copy(path, tmp_path / f"bad-{sequences}.mcap",
                           [chunks[len(chunks) // 2][0] + 200])
        with open_recording(bad) as rec:
            check = rec.integrity()
            assert not check.intact and check.damaged_chunks == 1
            got = rec.read()
            assert np.array_equal(got.counts, block.counts[got.seq.astype(np.int64)])
            hole = int(np.diff(got.seq.astype(np.int64)).max()) - 1
            assert check.lost_frames == hole  # the timeline says it too, for frames at the rate
            assert check.lost_frames_exact is sequences


def test_repair_makes_a_torn_damaged_log_whole_for_any_mcap_reader(log, tmp_path):
    path, block = log
    chunks = chunk_offsets(path)
    data = bytearray(path.read_bytes())
    data[chunks[8][0] + 500] ^= 0x10
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(bytes(data[: chunks[30][0] + 1000]))
    before = torn.read_bytes()
    fixed = tmp_path / "fixed.mcap"
    with open_recording(torn) as rec:
        check = rec.integrity()
        result = repair_log(rec, fixed)
    assert torn.read_bytes() == before  # the log repaired is only read
    assert result.frames == check.frames and result.lost_frames == check.lost_frames
    with open(fixed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        counts, kinds = [], []
        for _schema, channel, message in reader.iter_messages():
            if channel.topic == "/palpate/frames":
                r, c, ch, n = struct.unpack_from("<HHHI", message.data)
                off = 10 + 4 * n + 4 + 8 * n + 4 + 8 * n + 4
                counts.append(np.frombuffer(message.data, "<i2", n * r * c * ch, off).reshape(n, r, c, ch))
            else:
                kinds.append(json.loads(message.data)["kind"])
        assert {m.name for m in reader.iter_metadata()} >= {"palpate.device", "palpate.summary",
                                                           "palpate.repair"}
    got = np.concatenate(counts)
    assert len(got) == check.frames
    with open_recording(fixed) as rec2:
        c2 = rec2.integrity()
        assert c2.intact and c2.frames == check.frames and rec2.complete
        assert np.array_equal(rec2.read().counts, got)
        assert [e.kind for e in rec2.events].count("repair") == len(check.losses) + 1
        assert rec2.repair_meta["lost_frames"] == str(check.lost_frames)
    assert kinds.count("repair") == len(check.losses) + 1


def test_a_torn_log_with_a_damaged_metadata_record_is_one_named_error(tmp_path):
    """The mcap library raises its own EndOfFile on a record body shorter than its fields: that
    must become the reader's one-line error, not a traceback."""
    path = tmp_path / "meta.mcap"
    write_log(path, synthetic_block(2000, seed=2))
    data = bytearray(path.read_bytes()[:-5000])  # torn: no summary to fall back on
    off = 8
    while struct.unpack_from("<BQ", data, off)[0] != 0x0C or b"palpate.device" not in data[off:off + 40]:
        off += 9 + struct.unpack_from("<Q", data, off + 1)[0]
    data[off + 146:off + 162] = bytes(16)  # a zero length, then the rest read as the wrong fields
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="meta.mcap"):
        open_recording(path)
