"""``palpate record --source lsl:NAME`` against outlets written with plain pylsl (tests/lsl/pvdf_outlet.py)."""

from __future__ import annotations

import json

import numpy as np
import pylsl
import pytest
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

from devices.errors import DeviceError
from devices.log import open_recording
from devices.lsl_frames import (
    device_from_stream_info,
    frames_stream_info,
    jaw_channel_count,
    jaw_gaps_mm,
    jaw_samples,
)
from devices.types import DeviceInfo
from tests.lsl.conftest import palpate, palpate_popen, start_outlet
from tests.lsl.pvdf_outlet import pattern


@pytest.mark.parametrize("rows, cols, rate", [(3, 5, 500.0), (64, 64, 100.0), (1, 1, 1000.0)])
def test_record_an_independent_outlet(tmp_path, stream_name, stop_procs, rows, cols, rate):
    name = stream_name
    stop_procs.append(start_outlet(name, rows, cols, rate, seconds=30))
    out = tmp_path / "lsl.mcap"
    before_s = pylsl.local_clock()
    proc = palpate("record", "--source", f"lsl:{name}", "--out", str(out), "--duration", "1.5")
    after_s = pylsl.local_clock()
    assert f"from lsl:{name} to" in proc.stdout
    info = json.loads(palpate("info", str(out), "--json").stdout)
    assert (info["rows"], info["cols"]) == (rows, cols)
    assert info["device"]["sample_rate_hz"] == rate
    assert info["device"]["device_id"] == "independent-outlet"
    assert info["device"]["volts_per_count"] == [1e-06, 1e-05]
    assert info["pitch_mm"] == 1.5
    assert info["source"] == f"lsl:{name}" and info["lsl_times"] is True
    # about 1.5 s from the first frame (the machine may be loaded: not a timing test), every
    # frame of the span it covers, none lost (gaps) and none twice (the pattern below)
    assert 0.5 * rate <= info["frames"] <= 3.0 * rate
    assert info["gap_count"] == 0
    assert info["frames"] == round(info["duration_s"] * rate)
    with open_recording(out) as rec:
        block = rec.read()
    assert len(block) == info["frames"]
    # the outlet's pattern, frame after frame: channel order [row][col][channel] kept
    k0 = int(block.counts[0, 0, 0, 0]) + 1000
    first = next(k for k in range(k0, k0 + 2000 * 50, 2000)
                 if np.array_equal(pattern(k, 1, rows, cols), block.counts[:1]))
    assert np.array_equal(block.counts, pattern(first, len(block), rows, cols))
    period_us = np.diff(block.device_time_us.astype(np.int64))
    assert np.all(np.abs(period_us - 1e6 / rate) <= 1.0)  # the sender's timestamps, in us
    # and the LSL times beside them: the same stamps on this host's LSL clock (one clock offset
    # per connection, about 0 on one machine), taken while record ran
    lsl = block.lsl_time_s
    assert lsl is not None and len(lsl) == len(block)
    offset_s = lsl - block.device_time_us / 1e6
    assert np.ptp(offset_s) < 2e-6 and abs(offset_s[0]) < 0.01
    assert before_s - 0.1 < lsl[0] and lsl[-1] < after_s
    # as an independent MCAP client reads it, from the schema text in the file
    with open(out, "rb") as f:
        decoded = [m for _s, _c, _msg, m in make_reader(f, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages(topics=["/palpate/frames"])]
    assert np.array_equal(np.concatenate([np.asarray(m.lsl_time_s) for m in decoded]), lsl)
    # and as a reviewer exports them, to line the frames up with an XDF file
    csv_path = tmp_path / "frames.csv"
    palpate("export", str(out), "--csv", str(csv_path), "--per", "frame")
    with open(csv_path) as f:
        assert f.readline().split(",")[:5] == ["t_s", "frame", "seq", "device_time_us", "lsl_time_s"]
    assert np.allclose(np.loadtxt(csv_path, delimiter=",", skiprows=1, usecols=4, ndmin=1), lsl,
                       rtol=0.0, atol=1e-6)


FAULTS = {
    "channels": "channels, but desc/palpate describes 2x3x2 = 12",
    "float32": "channel format float32, expected int16",
    "no-desc": "no desc/palpate element",
    "bad-rows": "desc/palpate/rows = 'sixteen' is not a whole number",
    "rate": "nominal rate 400 Hz, but desc/palpate/sample_rate_hz is 200 Hz",
    "type": "type 'EEG', expected 'PVDF'",
}


def test_malformed_streams_are_refused_with_one_line(tmp_path, stream_name, stop_procs):
    names = {fault: f"{stream_name}-{fault}" for fault in FAULTS}
    for fault, name in names.items():
        stop_procs.append(start_outlet(name, 2, 3, 200.0, seconds=30, fault=fault))
    records = {fault: palpate_popen("record", "--source", f"lsl:{name}", "--out",
                                    str(tmp_path / f"{fault}.mcap"), "--duration", "1")
               for fault, name in names.items()}
    stop_procs.extend(records.values())
    for fault, proc in records.items():
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 2, (fault, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, (fault, err)
        assert lines[0].startswith(f"palpate record: error: LSL stream '{names[fault]}': "), err
        assert FAULTS[fault] in lines[0], err
        assert not (tmp_path / f"{fault}.mcap").exists()


@pytest.mark.parametrize("info", [
    DeviceInfo(1, 1, 1.0, (1e-6, 1e-5), 0.25, ""),
    DeviceInfo(64, 64, 10000.0, (2.0**-12, 0.1 / 3), 2.5, "PT-\u00e9-64"),
])
def test_the_frames_description_round_trips(info):
    stream = frames_stream_info(pylsl, info, "palpate-frames", "x")
    assert stream.channel_count() == info.rows * info.cols * 2 + 2  # the films, then the jaw gap
    assert device_from_stream_info(stream) == info and jaw_channel_count(stream) == 2
    labels = stream.desc().child("channels").first_child()
    assert labels.child_value("label") == "r0c0_rigid"
    assert labels.next_sibling().child_value("label") == "r0c0_total"
    last = stream.desc().child("channels").last_child()
    assert (last.child_value("label"), last.child_value("unit")) == ("jaw_gap_um", "um")
    plain = frames_stream_info(pylsl, info, "palpate-frames", "x", jaw=False)  # as another program's
    assert plain.channel_count() == info.rows * info.cols * 2 and jaw_channel_count(plain) == 0
    assert device_from_stream_info(plain) == info


def test_the_jaw_gap_travels_to_the_micrometre():
    gaps = np.array([np.nan, 0.0, 0.001, 3.25, 12.345, 32.768, 99.999, 100.0])
    samples = jaw_samples(gaps, len(gaps))
    assert samples.dtype == np.int16 and samples[0].tolist() == [-1, -1]
    back = jaw_gaps_mm(samples)
    assert np.isnan(back[0])
    np.testing.assert_array_equal(np.round(back[1:] * 1000), np.round(gaps[1:] * 1000))
    assert jaw_gaps_mm(jaw_samples(None, 3)) is None  # a device without a jaw encoder


def test_a_force_only_frames_description_round_trips_and_says_so():
    info = DeviceInfo(4, 3, 50.0, (1e-3,), 5.0, "pad", films=1)
    stream = frames_stream_info(pylsl, info, "palpate-frames", "x")
    assert stream.channel_count() == 12 + 2  # one film per taxel, then the jaw gap's two channels
    assert device_from_stream_info(stream) == info
    desc = stream.desc().child("palpate")
    assert desc.child_value("films") == "1" and desc.child_value("measures") == "force only"
    assert stream.desc().child("channels").first_child().child_value("label") == "r0c0_force"


def test_a_missing_desc_field_is_named():
    info = pylsl.StreamInfo("half", "PVDF", 12, 100.0, "int16", "x")
    d = info.desc().append_child("palpate")
    for key, value in (("rows", "2"), ("cols", "3"), ("pitch_mm", "1")):
        d.append_child_value(key, value)
    with pytest.raises(DeviceError, match=r"LSL stream 'half': desc/palpate/sample_rate_hz is missing"):
        device_from_stream_info(info)


def test_the_window_shows_an_lsl_sensor(tmp_path, stream_name, stop_procs):
    """``screenshot --source lsl:NAME``: the real window, streaming a remote 16x8 sensor."""
    name = stream_name
    stop_procs.append(start_outlet(name, 16, 8, 1000.0, seconds=30))
    out = tmp_path / "lsl.png"
    proc = palpate("screenshot", "--source", f"lsl:{name}", "--out", str(out), "--after", "3",
                   "--json")
    shot = json.loads(proc.stdout)
    assert shot["state"] == "streaming"
    assert out.stat().st_size > 10_000
