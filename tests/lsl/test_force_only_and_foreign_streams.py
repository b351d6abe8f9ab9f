"""LSL and sensors beyond Palpate's own: a force-only log published (its streams say so), and another
program's stream, with no desc/palpate, read with a device file."""

from __future__ import annotations

import threading
import time

import numpy as np
import pylsl
import pytest

from devices.log import LogWriter, open_recording
from devices.lsl_source import LslSource
from devices.types import DeviceInfo, FrameBlock, SourceState
from feedback.device_config import load_device_config
from tests import board_emulator as board
from tests.lsl.conftest import palpate, palpate_popen


def _resolve(name: str, source: str, timeout_s: float = 20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        found = pylsl.resolve_bypred(f"name='{name}' and contains(source_id, '{source}')", 1, 1.0)
        if found:
            return found[0]
    raise AssertionError(f"no stream {name} of {source}")


@pytest.fixture
def force_only_log(tmp_path):
    device = tmp_path / "pad.toml"
    device.write_text('[device]\nrows = 3\ncols = 4\nfilms = 1\npitch_mm = 1.0\nsample_rate_hz = 100.0\n'
                      'volts_per_count = [1e-5]\n[films]\nforce_mv_per_n = 66.0\n[amplifier]\ncoupling = "dc"\n')
    info = load_device_config(device).info
    log = tmp_path / "pad.mcap"
    n = 400
    counts = np.zeros((n, 3, 4, 1), np.int16)
    counts[50:350, 1, 2, 0] = 2000
    with LogWriter(log, info, source="test", attachments={"device_file": ("application/toml", device.read_bytes())}) as w:
        w.write_block(FrameBlock(info, counts, np.arange(n), (np.arange(n) * 10_000).astype(np.uint64),
                                 time.monotonic() + np.arange(n) * 0.01))
    return log, info


def test_a_force_only_log_publishes_forces_and_says_it_measures_force_only(force_only_log, stop_procs):
    log, info = force_only_log
    assert info.films == 1
    proc = palpate_popen("stream", "--source", f"log:{log}", "--raw", "--wait-for-inlet", "20")
    stop_procs.append(proc)
    maps = _resolve("palpate-map", str(log))
    frames = _resolve("palpate-frames", str(log))
    m_in, f_in = pylsl.StreamInlet(maps), pylsl.StreamInlet(frames)
    m_full, f_full = m_in.info(timeout=10), f_in.info(timeout=10)
    desc = m_full.desc().child("palpate")
    assert desc.child_value("measures") == "force only" and desc.child_value("units") == "N"
    assert m_full.desc().child("channels").first_child().child_value("type") == "force"
    fdesc = f_full.desc().child("palpate")
    assert fdesc.child_value("films") == "1" and fdesc.child_value("measures") == "force only"
    assert f_full.channel_count() == 12 + 2  # one film per taxel, then the jaw gap's two channels
    values = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30 and proc.poll() is None:
        data, _ts = m_in.pull_chunk(timeout=0.2)
        values.extend(data)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    values = np.array(values)
    newtons_per_count = 1e-5 / (66.0 * 1e-3)
    peak = np.nanmax(values[:, 1 * 4 + 2])
    assert peak == pytest.approx(2000 * newtons_per_count, rel=1e-5)  # the taxel's force, in N
    assert np.nanmax(np.delete(values, 6, axis=1)) == pytest.approx(0.0, abs=1e-9)


def _foreign_outlet(name: str, values_of, n_values: int, rate: float, stop: threading.Event, fmt="float32"):
    """Another program's stream: type Pressure, no desc/palpate, values column by column."""
    info = pylsl.StreamInfo(name, "Pressure", n_values, rate, fmt, f"lab-rig-{name}")
    outlet = pylsl.StreamOutlet(info)
    k, t0 = 0, time.monotonic()
    while not stop.is_set():
        due = int((time.monotonic() - t0) * rate)
        if due > k:
            outlet.push_chunk([values_of(i).tolist() for i in range(k, due)])
            k = due
        time.sleep(0.005)


def test_another_programs_stream_is_read_with_its_device_file(tmp_path, stream_name):
    wire = '[wire]\nformat = "text"\norder = "column-major"\nscale = 10.0\n'
    path = tmp_path / "rig.toml"
    path.write_text(board.device_file_text(2, 3, 2, 100.0, wire))
    device = load_device_config(path)

    def values_of(k):  # kPa-like floats, column by column, films interleaved
        return (np.arange(12) + (k % 50)) / 10.0

    refused = LslSource(stream_name)
    stop = threading.Event()
    outlet = threading.Thread(target=_foreign_outlet, args=(stream_name, values_of, 12, 100.0, stop), daemon=True)
    outlet.start()
    try:
        refused.start()
        t0 = time.monotonic()
        while refused.error is None and time.monotonic() - t0 < 20:
            time.sleep(0.05)
        assert "type 'Pressure', expected 'PVDF'" in str(refused.error)
        src = LslSource(stream_name, described=device.info, layout=device.wire.layout)
        src.start()
        blocks, t0 = [], time.monotonic()
        while sum(len(b) for b in blocks) < 150 and time.monotonic() - t0 < 30:
            b = src.read(timeout=0.2)
            if b is not None:
                blocks.append(b)
        assert src.state is SourceState.STREAMING and src.error is None
        src.stop()
    finally:
        refused.stop()
        stop.set()
        outlet.join(5)
    got = FrameBlock.concatenate(blocks)
    assert got.info == device.info and src.stats.corrupt == 0
    for frame in got.counts[:20]:
        k0 = int(frame[0, 0, 0])  # value 0 of frame k is (k % 50) / 10, times the scale 10
        want = np.transpose((np.arange(12) + k0).reshape(3, 2, 2), (1, 0, 2))  # columns -> rows
        np.testing.assert_array_equal(frame, want)


def test_record_reads_another_programs_stream_with_a_device_file(tmp_path, stream_name):
    path = tmp_path / "rig.toml"
    path.write_text(board.device_file_text(2, 2, 1, 50.0, '[wire]\nformat = "text"\n'))
    stop = threading.Event()
    outlet = threading.Thread(target=_foreign_outlet,
                              args=(stream_name, lambda k: np.full(4, float(k % 100)), 4, 50.0, stop, "int32"),
                              daemon=True)
    outlet.start()
    try:
        log = tmp_path / "rig.mcap"
        r = palpate("record", "--source", f"lsl:{stream_name}", "--device-file", str(path), "--out", str(log),
                    "--duration", "1.5", check=False)
    finally:
        stop.set()
        outlet.join(5)
    assert r.returncode == 0, r.stderr
    with open_recording(log) as rec:
        assert rec.info == DeviceInfo(2, 2, 50.0, (1e-5,), 1.0, "independent-board", films=1)
        counts = rec.read().counts
    k = counts[:, 0, 0, 0].astype(np.int64)
    assert len(k) >= 60 and np.all(np.diff(k) % 100 == 1) and (counts == k[:, None, None, None]).all()
