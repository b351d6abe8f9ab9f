"""Boards described by a device file's [wire]: the worked examples, round trips, hostile input, errors.

The decoders of ``devices/decoders/`` go through what protocol v1's goes through
(tests/devices/test_protocol.py): the documented bytes both ways, hypothesis
round trips over every option, and hostile input (a megabyte line, NaN, a value
out of range, a half frame at start-up). The pty tests are in test_board_links.py.
"""

import re
import time
import tomllib
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.decoders.base import ArrivalClock, ValueLayout
from devices.decoders.binary import checksum
from devices.errors import FileFormatError
from devices.silence import SilenceCheck
from devices.types import DeviceInfo, FrameBlock
from feedback.device_config import parse_device_config

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
DEVICE = """
[device]
id = "PT-demo"
rows = {rows}
cols = {cols}
films = {films}
pitch_mm = 2.5
sample_rate_hz = {rate}
volts_per_count = {vpc}
[films]
{films_keys}
[amplifier]
tau_s = 2.0
"""
DOC_COUNTS = np.array([[[120, -35], [0, 1000]], [[-1, 256], [32767, -32768]]], dtype=np.int16)


def device_text(rows=2, cols=2, films=2, rate=1000.0, wire=""):
    keys = "rigid_mv_per_n = 5.0\ntotal_mv_per_n = 60.0\n[sensor]\narea_ratio = 11.6" if films == 2 \
        else "force_mv_per_n = 60.0"
    vpc = "[0.000244140625, 0.0001220703125]" if films == 2 else "[0.000244140625]"
    return DEVICE.format(rows=rows, cols=cols, films=films, rate=rate, vpc=vpc, films_keys=keys) + wire


def config(wire: str, **device):
    return parse_device_config(tomllib.loads(device_text(wire=wire, **device)), "board.toml")


def doc_block(title: str, which: int) -> str:
    """The ``which``-th fenced block after the heading ``title`` in docs/protocol.md."""
    section = DOC[DOC.index(title):]
    for _ in range(which + 1):
        start = section.index("```") + 3
        start = section.index("\n", start) + 1
        end = section.index("```", start)
        block, section = section[start:end], section[end + 3:]
    return block


def feed_all(decoder, data: bytes, sizes=None, t0=0.0):
    """Every event of ``data`` fed in pieces (sizes cycled), host times 1 ms apart."""
    events, i, k = [], 0, 0
    sizes = sizes or [len(data) or 1]
    while i < len(data):
        step = sizes[k % len(sizes)]
        events += decoder.feed(data[i:i + step], t0 + 0.001 * k)
        i += step
        k += 1
    return events


def frames_of(events):
    blocks = [e for e in events if isinstance(e, FrameBlock)]
    return FrameBlock.concatenate(blocks) if blocks else None


# ------------------------------------------------------------------ the worked examples

@pytest.mark.parametrize("title", ["## Worked example: a text board", "## Worked example: a binary board"])
def test_the_worked_examples_are_what_the_encoder_writes_and_the_decoder_reads(title):
    wire = doc_block(title, 0)
    cfg = config(wire)
    hexdump = doc_block(title, 2 if "text" in title else 1)
    wire_bytes = bytes.fromhex(hexdump.split("\n\n")[0].replace("\n", " ")) if "text" in title else \
        bytes.fromhex(hexdump.strip())
    sent = cfg.wire.encoder(cfg.info).frames(DOC_COUNTS[None], 7, np.array([1_000_000]))
    assert sent == [wire_bytes]
    if "text" in title:
        assert doc_block(title, 1).strip().encode() + b"\r\n" == wire_bytes
    dec = cfg.wire.decoder(cfg.info)
    block = frames_of(dec.feed(b"\r\n" + wire_bytes, 0.0))  # the board's first line end, then the frame
    np.testing.assert_array_equal(block.counts[0], DOC_COUNTS)
    assert dec.corrupt == 0 and dec.dropped == 0
    if "text" in title:
        assert block.device_time_us.tolist() == [0]  # the board's clock, from its first frame
    else:
        assert block.seq.tolist() == [7]  # the board's counter


def test_the_binary_example_annotation_matches_its_bytes():
    rows = doc_block("## Worked example: a binary board", 2).splitlines()
    data = bytes.fromhex(" ".join(r[:26] for r in rows))
    assert data == bytes.fromhex(doc_block("## Worked example: a binary board", 1).strip())
    # an independent reading of the annotation: big-endian int16, column-major, films in blocks
    values = np.frombuffer(data[4:20], ">i2").reshape(2, 2, 2)  # [film][col][row]
    np.testing.assert_array_equal(np.transpose(values, (2, 1, 0)), DOC_COUNTS)
    assert int.from_bytes(data[20:], "big") == crc16_ccitt_false(data[2:20])


# ------------------------------------------------------------------ checksums, by their standard check values

def crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_checksums_give_their_standard_check_values():
    assert checksum("crc16", b"123456789") == 0x29B1 == crc16_ccitt_false(b"123456789")
    assert checksum("crc16-modbus", b"123456789") == 0x4B37
    assert checksum("crc32", b"123456789") == 0xCBF43926
    assert checksum("sum8", bytes([200, 100])) == 44 and checksum("xor8", bytes([0x0F, 0xF1])) == 0xFE


# ------------------------------------------------------------------ round trips over every option

@st.composite
def text_wires(draw):
    rows, cols, films = draw(st.integers(1, 6)), draw(st.integers(1, 6)), draw(st.sampled_from((1, 2)))
    values = rows * cols * films
    ending = draw(st.sampled_from(("lf", "crlf", "cr", "none")))
    keys = {"format": "text", "line_ending": ending,
            "delimiter": draw(st.sampled_from((",", ";", "tab", "whitespace", "|"))),
            "order": draw(st.sampled_from(("row-major", "column-major"))),
            "films_layout": draw(st.sampled_from(("interleaved", "blocks")))}
    if draw(st.booleans()):
        keys.update(number="float", scale=draw(st.sampled_from((1.0, 4.0, 0.5, 100.0))))
    else:
        keys.update(number="integer", offset=float(draw(st.sampled_from((0, -512, 100)))))
    keys["leading"] = draw(st.sampled_from(([], ["seq"], ["time_us"], ["seq", "time_ms"], ["skip", "seq"])))
    if ending != "none":
        keys["lines_per_frame"] = draw(st.sampled_from([d for d in range(1, values + 1) if values % d == 0]))
        if draw(st.booleans()):
            keys["checksum"] = draw(st.sampled_from(("xor8", "sum8", "crc16")))
        if draw(st.booleans()):
            keys["prefix"] = draw(st.sampled_from(("$", "D:", "data ")))
        separator = draw(st.sampled_from((None, "marker", "blank")))
        if separator == "marker":
            keys["frame_marker"] = "Frame"
        elif separator == "blank":
            keys["blank_line_between_frames"] = True
    return (rows, cols, films), keys


def wire_toml(keys: dict) -> str:
    def value(v):
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        return repr(v)
    return "[wire]\n" + "".join(f"{k} = {value(v)}\n" for k, v in keys.items())


def counts_for(keys, shape, n, rng):
    """Counts every value of which the wire can carry exactly."""
    lo, hi = -3000, 3000
    counts = rng.integers(lo, hi, (n, *shape)).astype(np.int16)
    if keys.get("number") == "integer" and keys.get("scale", 1.0) != 1.0:
        counts -= counts % int(keys["scale"])
    return counts


@settings(max_examples=120, deadline=None)
@given(spec=text_wires(), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_text_round_trip(spec, seed, data):
    shape, keys = spec
    cfg = config(wire_toml(keys), rows=shape[0], cols=shape[1], films=shape[2], rate=200.0)
    rng = np.random.default_rng(seed)
    n = data.draw(st.integers(1, 12))
    counts = counts_for(keys, shape, n, rng)
    times_us = np.arange(n, dtype=np.int64) * 5000 + 123_000
    enc = cfg.wire.encoder(cfg.info)
    stream = enc.start() + b"".join(enc.frames(counts, 40, times_us))
    if keys["line_ending"] == "none":
        stream += enc.start()  # the last value needs a separator after it
    sizes = data.draw(st.lists(st.integers(1, 97), min_size=1, max_size=6))
    dec = cfg.wire.decoder(cfg.info)
    # the board starts after the port opened (a link quiet at the open: its first byte begins a frame)
    got = frames_of(feed_all(dec, stream, sizes, t0=time.monotonic() + 1.0))
    assert dec.corrupt == 0, dec.rejects.first
    np.testing.assert_array_equal(got.counts, counts)
    if "seq" in keys["leading"]:
        assert dec.dropped == 0 and got.seq.tolist() == list(range(40, 40 + n))  # the board's counter
    if any(k.startswith("time") for k in keys["leading"]):
        step = {"time_us": 1, "time_ms": 1000}["time_us" if "time_us" in keys["leading"] else "time_ms"]
        assert (got.device_time_us.astype(np.int64) == (times_us - times_us[0]) // step * step).all()


BINARY_TYPES = {  # value type: (offset, scale) that carry int16 counts exactly
    "int8": (0.0, 1.0), "uint8": (-128.0, 1.0), "int16": (0.0, 1.0), "uint16": (-32768.0, 1.0),
    "int32": (0.0, 1.0), "uint32": (-32768.0, 1.0), "float32": (0.0, 0.25),
}


@st.composite
def binary_wires(draw):
    rows, cols, films = draw(st.integers(1, 8)), draw(st.integers(1, 8)), draw(st.sampled_from((1, 2)))
    vtype = draw(st.sampled_from(sorted(BINARY_TYPES)))
    offset, scale = BINARY_TYPES[vtype]
    fields = draw(st.permutations([
        {"field": "length", "type": draw(st.sampled_from(("uint16", "uint32"))),
         "covers": draw(st.sampled_from(("rest", "values", "count", "frame")))},
        {"field": "seq", "type": draw(st.sampled_from(("uint8", "uint16", "uint32")))},
        {"field": "time", "type": "uint32", "unit": draw(st.sampled_from(("us", "ms")))},
        {"field": "skip", "bytes": draw(st.integers(1, 3))},
    ]))
    header = fields[:draw(st.integers(0, 4))]
    keys = {"format": "binary", "sync": draw(st.sampled_from(("AA 55", "A5", "FF 00 FF 01", "7E 7E 00"))),
            "value_type": vtype, "byte_order": draw(st.sampled_from(("little", "big"))),
            "order": draw(st.sampled_from(("row-major", "column-major"))),
            "films_layout": draw(st.sampled_from(("interleaved", "blocks"))),
            "offset": offset, "scale": scale, "header": header,
            "checksum": draw(st.sampled_from(("none", "sum8", "xor8", "crc16", "crc16-modbus", "crc32"))),
            "checksum_from": draw(st.sampled_from(("sync", "after-sync", "values")))}
    return (rows, cols, films), keys


@settings(max_examples=120, deadline=None)
@given(spec=binary_wires(), seed=st.integers(0, 2**32 - 1), data=st.data())
def test_binary_round_trip(spec, seed, data):
    shape, keys = spec
    cfg = config(wire_toml(keys), rows=shape[0], cols=shape[1], films=shape[2], rate=200.0)
    rng = np.random.default_rng(seed)
    n = data.draw(st.integers(1, 10))
    lo, hi = (-128, 127) if keys["value_type"] in ("int8", "uint8") else (-32768, 32767)
    counts = rng.integers(lo, hi + 1, (n, *shape)).astype(np.int16)
    times_us = np.arange(n, dtype=np.int64) * 5000
    enc = cfg.wire.encoder(cfg.info)
    # bytes before the first frame (the tail of one the receiver joined in the middle of) are skipped, not
    # counted; without a checksum they hold no sync byte (a false sync there could pass: docs/protocol.md)
    frame_bytes = cfg.wire.frame_bytes
    junk = rng.integers(0, 256, data.draw(st.integers(0, frame_bytes - 1))).astype(np.uint8)
    if keys["checksum"] == "none":
        junk = junk[~np.isin(junk, list(bytes.fromhex(keys["sync"])))]
    junk = junk.tobytes()
    stream = junk + b"".join(enc.frames(counts, 5, times_us))
    if keys["checksum"] == "none":
        stream += bytes.fromhex(keys["sync"])  # without a checksum a frame is believed when the next sync follows
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(feed_all(dec, stream, data.draw(st.lists(st.integers(1, 200), min_size=1, max_size=5))))
    assert dec.corrupt == 0, dec.rejects.first
    np.testing.assert_array_equal(got.counts, counts)
    if any(f["field"] == "seq" for f in keys["header"]):
        assert dec.dropped == 0 and got.seq.tolist() == list(range(5, 5 + n))
    if any(f["field"] == "time" for f in keys["header"]):
        unit = next(f["unit"] for f in keys["header"] if f["field"] == "time")
        expected = times_us if unit == "us" else times_us // 1000 * 1000
        assert (got.device_time_us.astype(np.int64) == expected).all()
    assert dec.skipped_start_bytes == len(junk) and dec.skipped_bytes == 0


@pytest.mark.parametrize("order", ["row-major", "column-major"])
@pytest.mark.parametrize("films_layout", ["interleaved", "blocks"])
def test_the_value_layout_places_each_value_where_its_name_says(order, films_layout):
    """An independent statement of each layout: value i of the frame goes to (row, col, film)."""
    rows, cols, films = 3, 4, 2
    layout = ValueLayout(rows, cols, films, order, films_layout)
    values = np.arange(rows * cols * films, dtype=float)[None]
    counts = layout.counts(values)[0]
    for i in range(rows * cols * films):
        if films_layout == "interleaved":
            taxel, film = divmod(i, films)
        else:
            film, taxel = divmod(i, rows * cols)
        r, c = divmod(taxel, cols) if order == "row-major" else divmod(taxel, rows)[::-1]
        assert counts[r, c, film] == i
    np.testing.assert_array_equal(layout.values_of(counts[None]), values)


# ------------------------------------------------------------------ loud parsing: what is rejected and why

TEXT_16X8 = '[wire]\nformat = "text"\n'


def test_a_short_line_is_rejected_with_its_number_and_the_count_it_lacks():
    cfg = config(TEXT_16X8, rows=16, cols=8)
    good = " ".join(["7"] * 256).encode() + b"\n"
    short = " ".join(["7"] * 223).encode() + b"\n"
    dec = cfg.wire.decoder(cfg.info)
    frames = frames_of(dec.feed(b"\n" + good + good + short + good, 0.0))
    assert len(frames) == 3 and dec.corrupt == 1
    assert str(dec.rejects.first[0]).startswith("line 3: 223 values, expected 256: '7 7 7")


@pytest.mark.parametrize("line, why", [
    (b"1 2 x3 4 5 6 7 8", "line 1: 'x3' is not an integer"),
    (b"1 2 3 4 5 6 7 99999", "line 1: value 8 = 99999 is out of range"),
    (b"1 2 3 4 5 6 7", "line 1: 7 values, expected 8"),
    (b"1 2 3 4 5 6 7 8 9", "line 1: 9 values, expected 8"),
    (b"1 2 3 4 5 6 7 \xff\xfe", "line 1: '\\\\xff\\\\xfe' is not an integer"),
])
def test_each_bad_line_is_one_reject_naming_why(line, why):
    cfg = config(TEXT_16X8)
    dec = cfg.wire.decoder(cfg.info)
    good = b"1 2 3 4 5 6 7 8\n"
    got = frames_of(dec.feed(b"\n" + line + b"\n" + good, 0.0))
    assert len(got) == 1 and dec.corrupt == 1
    assert str(dec.rejects.first[0]).startswith(why), str(dec.rejects.first[0])


@pytest.mark.parametrize("token", [b"nan", b"inf", b"-inf", b"1e400"])
def test_nan_and_infinite_values_are_rejected(token):
    cfg = config('[wire]\nformat = "text"\nnumber = "float"\n')
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(b"\n1 2 3 " + token + b" 5 6 7 8\n1 2 3 4 5 6 7 8\n", 0.0))
    assert len(got) == 1 and dec.corrupt == 1
    assert "value 4 is" in dec.last_error and "not a finite number" in dec.last_error


def test_a_line_a_megabyte_long_is_one_reject_and_never_held():
    cfg = config(TEXT_16X8, rows=16, cols=8)
    dec = cfg.wire.decoder(cfg.info)
    good = " ".join(["5"] * 256).encode() + b"\n"
    dec.feed(b"\n" + good, 0.0)
    tracemalloc.start()
    try:
        for _ in range(256):  # 1 MiB of digits and spaces with no line end, in 4 KiB reads
            dec.feed(b"1 " * 2048, 0.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    got = frames_of(dec.feed(b"\n" + good, 0.0))
    assert len(got) == 1 and dec.corrupt == 1 and "longer than" in dec.last_error
    assert peak < 200_000, peak  # the longest line of the section and a read, not a megabyte


def test_a_half_line_at_start_up_is_skipped_not_counted():
    cfg = config(TEXT_16X8)
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(b"5 6 7 8\n1 2 3 4 5 6 7 8\n", 0.0))
    assert len(got) == 1 and dec.corrupt == 0 and dec.report()["skipped_start_bytes"] == 8


def test_a_line_that_starts_after_a_quiet_link_is_whole():
    cfg = config(TEXT_16X8)
    dec = cfg.wire.decoder(cfg.info)
    import time
    got = frames_of(dec.feed(b"1 2 3 4 5 6 7 8\n", time.monotonic() + 1.0))
    assert len(got) == 1 and dec.corrupt == 0


def test_a_multi_line_frame_cut_short_is_rejected_whole_and_the_marker_resynchronises():
    cfg = config('[wire]\nformat = "text"\nlines_per_frame = 2\nframe_marker = "F"\n')
    dec = cfg.wire.decoder(cfg.info)
    stream = b"\nF 1\n1 2 3 4\n5 6 7 8\nF 2\n1 2 3 4\nF 3\n1 2 3 4\n5 6 7 8\n"
    got = frames_of(dec.feed(stream, 0.0))
    assert len(got) == 2 and dec.corrupt == 1
    assert str(dec.rejects.first[0]).startswith("frame from line 5: 1 of 2 lines")


def test_lines_without_the_prefix_and_header_lines_are_skipped_and_counted_apart():
    cfg = config('[wire]\nformat = "text"\nprefix = "D:"\nheader_lines = 1\ndelimiter = ","\n')
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(b"\nr0c0,r0c1\nD:1,2,3,4,5,6,7,8\nBooting...\nD:1,2,3,4,5,6,7,8\n", 0.0))
    assert len(got) == 2 and dec.corrupt == 0
    r = dec.report()
    assert r["lines_without_prefix"] == 2 and r["first_line_without_prefix"] == "r0c0,r0c1"


def test_a_line_checksum_finds_a_flipped_digit():
    cfg = config('[wire]\nformat = "text"\nchecksum = "xor8"\ndelimiter = ","\n')
    enc, dec = cfg.wire.encoder(cfg.info), cfg.wire.decoder(cfg.info)
    line = enc.frames(DOC_COUNTS[None], 0, np.zeros(1, np.int64))[0]
    bad = line.replace(b"1000", b"1001")
    got = frames_of(dec.feed(b"\n" + bad + line, 0.0))
    assert len(got) == 1 and dec.corrupt == 1 and "xor8 checksum mismatch" in dec.last_error


def test_values_without_line_ends_are_framed_by_count_from_the_first_pause():
    cfg = config('[wire]\nformat = "text"\nline_ending = "none"\ndelimiter = "tab"\n')
    dec = cfg.wire.decoder(cfg.info)
    frame = ("\t".join(str(v) for v in DOC_COUNTS.ravel()) + "\t").encode()
    t = time.monotonic()
    assert frames_of(dec.feed(frame[9:], t)) is None  # joined mid-frame: where a frame begins is not known
    got = frames_of(dec.feed(frame * 2, t + 0.012))  # after a pause of 12 ms: a frame begins
    assert len(got) == 2 and dec.corrupt == 0 and dec.report()["skipped_start_bytes"] == len(frame) - 9
    np.testing.assert_array_equal(got.counts[1], DOC_COUNTS)
    got = frames_of(dec.feed(frame[:20], t + 0.013) + dec.feed(frame, t + 0.030))  # a frame cut short by a pause
    assert len(got) == 1 and dec.corrupt == 1 and "a pause of 10 ms or more began a new frame" in dec.last_error


BINARY_CRC = '[wire]\nformat = "binary"\nsync = "AA 55"\nheader = [{field = "seq", type = "uint8"}]\n' \
             'checksum = "crc16"\n'


def _binary_frames(wire, n, seq0=0):
    cfg = config(wire)
    counts = (np.arange(n)[:, None, None, None] + DOC_COUNTS[None] // 7).astype(np.int16)
    return cfg, counts, cfg.wire.encoder(cfg.info).frames(counts, seq0, np.zeros(n, np.int64))


def test_a_binary_frame_with_a_bad_crc_is_rejected_with_its_offset_and_the_next_kept():
    cfg, counts, frames = _binary_frames(BINARY_CRC, 3)
    bad = bytearray(frames[1])
    bad[6] ^= 0x10
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(frames[0] + bytes(bad) + frames[2], 0.0))
    assert got.seq.tolist() == [0, 2] and dec.corrupt == 1 and dec.dropped == 1
    assert str(dec.rejects.first[0]).startswith(f"frame at byte {len(frames[0])}: crc16 mismatch")


def test_a_binary_half_frame_at_start_up_and_a_megabyte_of_garbage_are_skipped_without_being_held():
    cfg, counts, frames = _binary_frames(BINARY_CRC, 2)
    dec = cfg.wire.decoder(cfg.info)
    rng = np.random.default_rng(3)
    tracemalloc.start()
    try:
        dec.feed(frames[0][7:], 0.0)  # the tail of a frame the board was sending when we joined
        for _ in range(256):
            dec.feed(rng.integers(0, 0xAA, 4096).astype(np.uint8).tobytes(), 0.0)  # no 0xAA: never a sync
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    got = frames_of(dec.feed(frames[1], 0.0))
    assert got.seq.tolist() == [1] and dec.corrupt == 0
    assert dec.skipped_start_bytes == len(frames[0]) - 7 + 256 * 4096
    assert peak < 100_000, peak


def test_a_wrong_length_field_is_rejected():
    wire = BINARY_CRC.replace('type = "uint8"}]', 'type = "uint8"}, {field = "length", type = "uint8"}]')
    cfg, counts, frames = _binary_frames(wire, 3)
    bad = bytearray(frames[1])
    bad[3] += 1
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(frames[0] + bytes(bad) + frames[2], 0.0))
    assert got.seq.tolist() == [0, 2] and "length field 17, expected 16" in dec.last_error


def test_without_a_checksum_a_false_sync_is_not_believed():
    wire = '[wire]\nformat = "binary"\nsync = "AA"\nvalue_type = "uint8"\noffset = -128\n'
    cfg = config(wire)
    enc = cfg.wire.encoder(cfg.info)
    frames = enc.frames(np.full((3, 2, 2, 2), 0x2A - 128, np.int16), 0, np.zeros(3, np.int64))
    # a stray 0xAA and a torn frame before the real ones: the candidate at it has no sync after it
    stream = b"\xaa\x01\x02" + b"".join(frames) + b"\xaa"
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(stream, 0.0))
    assert len(got) == 3 and (got.counts == 0x2A - 128).all()


# ------------------------------------------------------------------ schema: one line naming the key

@pytest.mark.parametrize("wire, needle", [
    ('[wire]\nformat = "csv"\n', "key 'wire.format' must be one of palpate-v1, binary, text"),
    ('[wire]\nformat = "text"\ndelimeter = ","\n', "key 'wire.delimeter' is not known"),
    ('[wire]\nformat = "text"\nvalues_per_line = 7\n', "key 'wire.values_per_line' is 7 on each of 1 lines, "
                                                       "but [device] rows x cols x films = 2 x 2 x 2 = 8"),
    ('[wire]\nformat = "text"\nlines_per_frame = 3\n', "key 'wire.lines_per_frame' does not divide"),
    ('[wire]\nformat = "text"\ndelimiter = "7"\n', "key 'wire.delimiter' must be one printable character"),
    ('[wire]\nformat = "text"\nline_ending = "none"\nlines_per_frame = 2\n', "key 'wire.line_ending' is none"),
    ('[wire]\nformat = "text"\nleading = ["clock"]\n', "key 'wire.leading' must list only"),
    ('[wire]\nformat = "binary"\n', "key 'wire.sync' is missing"),
    ('[wire]\nformat = "binary"\nsync = "AA GG"\n', "key 'wire.sync' must be a list of bytes"),
    ('[wire]\nformat = "binary"\nsync = [170, 300]\n', "key 'wire.sync' must be a list of bytes"),
    ('[wire]\nformat = "binary"\nsync = "AA"\ncount = 7\n', "key 'wire.count' is 7, but [device]"),
    ('[wire]\nformat = "binary"\nsync = "AA"\nchecksum = "crc8"\n', "key 'wire.checksum' must be one of"),
    ('[wire]\nformat = "binary"\nsync = "AA"\nheader = [{field = "crc"}]\n', "key 'wire.header[0].field' must"),
    ('[wire]\nformat = "binary"\nsync = "AA"\nscale = 0\n', "key 'wire.scale' must not be 0"),
    ('[wire]\nbaudrate = 0\n', "key 'wire.baudrate' must be an integer in [50, 20000000]"),
])
def test_a_bad_wire_section_is_one_line_naming_the_key(wire, needle):
    with pytest.raises(FileFormatError) as exc:
        config(wire)
    text = str(exc.value)
    assert "\n" not in text and text.startswith("device file board.toml: ")
    assert needle in text, text


def test_a_device_file_without_wire_is_protocol_v1():
    cfg = config("")
    assert cfg.wire.name == "palpate-v1" and cfg.wire.baudrate == 2_000_000


# ------------------------------------------------------------------ times and losses without a counter

def test_the_arrival_clock_spaces_frames_at_the_nominal_rate_and_sees_no_loss_in_jitter():
    rng = np.random.default_rng(0)
    rate = 1000.0
    clock = ArrivalClock(rate)
    sent, t = 0, 0.0
    idx_all = []
    while sent < 20_000:  # 20 s: reads every 1-12 ms, each 0-3 ms late, a board 2 % slow
        t += rng.uniform(0.001, 0.012)
        due = int(t * rate / 1.02) - sent
        if due <= 0:
            continue
        idx, missing = clock.stamp(due, t + rng.uniform(0, 0.003))
        assert missing == 0
        idx_all.append(idx)
        sent += due
    idx = np.concatenate(idx_all)
    assert (np.diff(idx) == 1).all() and clock.inferred == 0


@pytest.mark.parametrize("lost", [25, 100, 1000])
def test_the_arrival_clock_infers_a_loss_from_the_delay_once_the_next_read_confirms_it(lost):
    clock = ArrivalClock(1000.0)
    for k in range(200):  # 10 frames every 10 ms
        clock.stamp(10, 0.01 * k + 0.009)
    first = 0.01 * 200 + lost * 0.001 + 0.009
    assert clock.stamp(10, first)[1] == 0  # one late read: maybe the link's delay
    idx, missing = clock.stamp(10, first + 0.01)  # late too: frames were lost
    assert missing == lost and idx[0] == 2010 + lost


def test_one_late_read_alone_is_the_links_delay_not_a_loss():
    """The host was not scheduled for 40 ms and found only old frames; the next read is on time."""
    clock = ArrivalClock(1000.0)
    for k in range(200):
        clock.stamp(10, 0.01 * k + 0.009)
    assert clock.stamp(10, 2.009 + 0.040)[1] == 0
    assert clock.stamp(10, 2.019)[1] == 0 and clock.stamp(10, 2.029)[1] == 0 and clock.inferred == 0


def test_silent_zeros_and_stuck_channels_are_found():
    check = SilenceCheck(stuck_after=50)
    rng = np.random.default_rng(1)
    counts = rng.integers(-100, 100, (120, 2, 2, 2)).astype(np.int16)
    counts[:, 1, 1, 0] = 7  # stuck
    counts[10:20] = 0  # ten frames of zeros
    assert check.add(counts[:60]) == 10 and check.add(counts[60:]) == 0
    assert check.zero_frames == 10
    assert check.stuck().tolist() == [[1, 1, 0]]
    check.add(np.ones((1, 2, 2, 2), np.int16))  # it moved
    assert check.stuck().tolist() == []


def test_a_board_counter_wraps_and_counts_losses_exactly():
    cfg = config(BINARY_CRC)
    enc = cfg.wire.encoder(cfg.info)
    counts = np.zeros((600, 2, 2, 2), np.int16) + 3
    frames = enc.frames(counts, 0, np.zeros(600, np.int64))
    kept = [f for i, f in enumerate(frames) if i % 97 != 50]  # 6 lost, across the uint8 wraps
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(b"".join(kept), 0.0))
    assert len(got) == 594 and dec.dropped == 6 and dec.dropped_inferred == 0
    assert re.fullmatch(r"\d+", str(int(got.seq[-1]))) and int(got.seq[-1]) == 599


def test_a_force_only_board_is_read_with_one_film():
    cfg = config('[wire]\nformat = "text"\n', films=1)
    assert cfg.info.films == 1 and cfg.force_only
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(b"\n1 2 3 4\n", 0.0))
    assert got.counts.shape == (1, 2, 2, 1) and got.counts.ravel().tolist() == [1, 2, 3, 4]
    assert got.info == DeviceInfo(2, 2, 1000.0, (0.000244140625,), 2.5, "PT-demo", films=1)


@pytest.mark.parametrize("value, why", [(float("nan"), "value 3 is nan, not a finite number"),
                                        (float("inf"), "value 3 is inf, not a finite number"),
                                        (40000.0, "value 3 = 40000 is out of range")])
def test_a_binary_frame_with_nan_or_a_value_out_of_range_is_rejected_naming_it(value, why):
    wire = ('[wire]\nformat = "binary"\nsync = "AA 55"\nvalue_type = "float32"\n'
            'header = [{field = "seq", type = "uint8"}]\nchecksum = "crc32"\n')
    cfg = config(wire)
    enc = cfg.wire.encoder(cfg.info)
    good = enc.frames(np.ones((3, 2, 2, 2), np.int16), 0, np.zeros(3, np.int64))
    values = np.ones(8, "<f4")
    values[2] = value
    body = bytes([1]) + values.tobytes()
    import zlib
    bad = b"\xaa\x55" + body + zlib.crc32(body).to_bytes(4, "little")  # a well-formed frame of a bad value
    dec = cfg.wire.decoder(cfg.info)
    got = frames_of(dec.feed(good[0] + bad + good[2], 0.0))
    assert got.seq.tolist() == [0, 2] and dec.corrupt == 1 and dec.dropped == 1
    assert str(dec.rejects.first[0]).startswith(f"frame at byte {len(good[0])}: {why}"), str(dec.rejects.first[0])
