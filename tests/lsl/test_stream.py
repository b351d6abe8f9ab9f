"""``palpate stream`` read by plain pylsl inlets, as LabRecorder or a lab's script would."""

from __future__ import annotations

import csv
import json
import time
import warnings
from pathlib import Path

import numpy as np
import pylsl
import pytest

from devices.emulator import SyntheticGenerator, default_info
from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, LogWriter, open_recording
from devices.types import FrameBlock
from feedback.calibration import default_calibration_path
from feedback.device_config import DEFAULT_DEVICE
from tests.lsl.conftest import palpate, palpate_popen


def _resolve_all(names, source: str, timeout: float = 15.0) -> dict:
    """The named streams of ``source`` (other runs on this machine have others), in order."""
    t0 = time.monotonic()
    found = {}
    while len(found) < len(names) and time.monotonic() - t0 < timeout:
        pred = f"starts-with(name, 'palpate-') and contains(source_id, '{source}')"
        for info in pylsl.resolve_bypred(pred, len(names), 2.0):
            found.setdefault(info.name(), info)
    assert set(found) >= set(names), sorted(found)
    return {n: found[n] for n in names}


def _pull_all(inlets: dict, until_done, timeout_s: float = 60.0) -> dict:
    """Pull every inlet until ``until_done()`` and one more quiet round."""
    got = {name: ([], []) for name in inlets}
    t0 = time.monotonic()
    done_at = None
    while time.monotonic() - t0 < timeout_s:
        quiet = True
        for name, inlet in inlets.items():
            data, stamps = inlet.pull_chunk(timeout=0.05, max_samples=4096)
            if stamps:
                quiet = False
                got[name][0].extend(data)
                got[name][1].extend(stamps)
        if done_at is None and until_done():
            done_at = time.monotonic()
        if done_at is not None and quiet and time.monotonic() - done_at > 0.3:
            break
    return got


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """3 s of the emulator's synthetic tissue (a hard bump) with a marker at 1.5 s.

    Written without jaw gaps: the pipeline's thickness tracker (feedback/thickness.py)
    resolves contact onset per block, so with gaps its maps depend on how the frames
    are chopped, and a replay is chopped unlike the log's chunks that analyze reads.
    """
    info = default_info()
    n = 3000
    counts = SyntheticGenerator(info, seed=1).generate(n)
    seq = np.arange(n, dtype=np.uint32)
    block = FrameBlock(info, counts, seq, seq.astype(np.uint64) * 1000, 50.0 + seq / 1000.0)
    path = tmp_path_factory.mktemp("stream") / "synthetic.mcap"
    attachments = {DEVICE_ATTACHMENT: ("application/toml", Path(DEFAULT_DEVICE).read_bytes()),
                   CALIBRATION_ATTACHMENT: ("application/toml", default_calibration_path().read_bytes())}
    with LogWriter(path, info, source="test synthetic", attachments=attachments) as w:
        for a in range(0, n, 64):
            w.write_block(block.slice(a, min(a + 64, n)))
            if a == 1472:
                w.write_event("marker", "probe on the bump")
    return path


def test_stream_of_a_log_publishes_what_analyze_reads(sim_log, tmp_path):
    analysis = json.loads(palpate("analyze", str(sim_log), "--json").stdout)
    rows, cols = analysis["rows"], analysis["cols"]
    proc = palpate_popen("stream", "--source", f"log:{sim_log}", "--raw", "--select", "9,4",
                         "--json")
    try:
        # the log plays once the map stream has an inlet: subscribe to it last
        infos = _resolve_all(("palpate-events", "palpate-frames", "palpate-force", "palpate-map"),
                             f"log:{sim_log}")
        inlets = {}
        for name, info in infos.items():
            inlet = pylsl.StreamInlet(info)
            inlet.time_correction(timeout=5.0)
            inlet.open_stream(timeout=5.0)
            inlets[name] = inlet
        full = {name: inlet.info(timeout=5.0) for name, inlet in inlets.items()}
        got = _pull_all(inlets, lambda: proc.poll() is not None)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "no authentication" in err
    summary = json.loads(out)

    m = full["palpate-map"]
    assert (m.type(), m.channel_count(), m.channel_format()) == ("TactileMap", rows * cols,
                                                                pylsl.cf_float32)
    assert m.nominal_srate() == pytest.approx(1000.0 / analysis["frame_stats"]["hop_frames"])
    desc = m.desc().child("palpate")
    assert (desc.child_value("rows"), desc.child_value("cols")) == (str(rows), str(cols))
    assert desc.child_value("units") == "kPa"
    assert desc.child_value("device_id") == "palpate-emulator"
    assert desc.child_value("pitch_mm") == "2.5"
    assert "embedded" in desc.child_value("calibration")
    ch = m.desc().child("channels").first_child()
    labels = []
    while not ch.empty():
        labels.append(ch.child_value("label"))
        ch = ch.next_sibling()
    assert labels == [f"r{r}c{c}" for r in range(rows) for c in range(cols)]

    maps = np.array(got["palpate-map"][0], dtype=np.float32)
    stamps = np.array(got["palpate-map"][1])
    force = np.array(got["palpate-force"][0])
    assert force.shape == (len(maps), 2)
    live = np.isfinite(force[:, 0])  # a "no data" sample has NaN force as well
    assert np.isnan(maps[~live]).all()
    # every map of the log (the stream waited for this inlet), then "no data" at the end of the log
    assert summary["maps"] == len(maps) == analysis["maps"] + 1
    assert live[:-1].all() and not live[-1]
    # at the map rate: one sample per hop of the log, stamped at arrival
    assert np.median(np.diff(stamps[live])) == pytest.approx(m.nominal_srate() ** -1, rel=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(maps[live], axis=0)
    for t in analysis["taxels"]:
        value = median[t["row"] * cols + t["col"]]
        if t["modulus_kpa"] is not None:
            assert value == pytest.approx(t["modulus_kpa"], rel=1e-5), t
        elif t["flag"] == "softer than measurable":
            assert value == -np.inf
        elif t["flag"] == "stiffer than measurable":
            assert value == np.inf
        else:
            assert np.isnan(value)
    assert sum(t["modulus_kpa"] is not None for t in analysis["taxels"]) > rows * cols // 2

    # force: the grasp force in N and taxel (9, 4)'s force ratio, window by window as export says
    assert np.nanmax(force[:, 0]) == pytest.approx(analysis["frame_stats"]["max_grasp_force_n"],
                                                   rel=1e-4)
    assert full["palpate-force"].desc().child("palpate").child_value("selected_taxel") == "9,4"
    csv_path = tmp_path / "windows.csv"
    palpate("export", str(sim_log), "--csv", str(csv_path), "--per", "window")
    with csv_path.open() as f:
        ratio = [float(r["force_ratio"] or "nan") for r in csv.DictReader(f)
                 if (r["row"], r["col"]) == ("9", "4")]
    assert len(ratio) == analysis["maps"] == np.count_nonzero(live)
    np.testing.assert_allclose(force[live, 1], ratio, rtol=1e-5)
    assert np.isfinite(ratio).sum() >= len(ratio) // 4  # enough windows with a ratio to compare

    # raw frames: the log's counts, bit for bit, in [row][col][channel] order, then the jaw gap
    # (this log has none: -1 mm, -1 um)
    frames = np.array(got["palpate-frames"][0], dtype=np.int16)
    with open_recording(sim_log) as rec:
        block = rec.read()
    assert frames.shape == (len(block), rows * cols * 2 + 2)
    assert np.array_equal(frames[:, :-2], block.counts.reshape(len(block), -1))
    assert (frames[:, -2:] == -1).all()
    frame_stamps = np.array(got["palpate-frames"][1])
    assert np.all(np.diff(frame_stamps) > 0)  # one stamp per frame, in order
    assert np.median(np.diff(frame_stamps)) == pytest.approx(1e-3, rel=0.05)
    assert full["palpate-frames"].desc().child("palpate").child_value("sample_rate_hz") == "1000.0"

    # events: strict JSON, the alert edges analyze finds (then cleared when the log ends)
    assert full["palpate-events"].type() == "Markers"
    events = [json.loads(s[0]) for s in got["palpate-events"][0]]
    alerts = [(e["alert"], e["active"]) for e in events if e["kind"] == "alert"]
    expected = [(a["kind"], a["state"] == "raised") for a in analysis["alerts"]]
    assert alerts[:len(expected)] == expected
    assert all(not active for _, active in alerts[len(expected):])
    assert expected, "the synthetic bump raises no alert: the events check would check nothing"
    markers = [e for e in events if e["kind"] == "marker"]
    assert [m["text"] for m in markers] == ["probe on the bump"]
    assert markers[0]["log_time_s"] == pytest.approx(1.472, abs=0.065)


def test_a_live_stream_publishes_every_frame_it_reads_for_its_duration_in_order(tmp_path):
    """``stream --source sim:... --raw --duration 3``: the inlet gets every frame the command read
    (its --json says how many), stamped strictly forward, and no more than 3 s of them. On main the
    summary said 15020 frames and 14420 were published, --duration 20 streamed 21.05 s of frames,
    and 13 of 12,469 time stamps went back."""
    from resources import resource_path

    tissue = tmp_path / f"liver-{tmp_path.name}.toml"  # its own source_id: no other run's streams
    tissue.write_bytes(resource_path("tissues", "liver-with-tumour.toml").read_bytes())
    proc = palpate_popen("stream", "--source", f"sim:{tissue}", "--raw", "--duration", "3", "--json")
    try:
        found = []
        deadline = time.monotonic() + 20
        while not found and time.monotonic() < deadline:
            found = pylsl.resolve_bypred(f"name='palpate-frames' and contains(source_id, '{tissue}')",
                                         1, 2.0)
        assert found, "no palpate-frames stream of this run"
        inlet = pylsl.StreamInlet(found[0])
        # no time_correction first: the stream lasts 3 s, and a correction that waits on a loaded
        # machine (it timed out at 5 s in CI) would outlive it; the stamps are checked against each other
        inlet.open_stream(timeout=5.0)
        got = _pull_all({"palpate-frames": inlet}, lambda: proc.poll() is not None)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    frames, stamps = np.array(got["palpate-frames"][0]), np.array(got["palpate-frames"][1])
    # every frame read is published; the inlet gets those from when it joined (LSL keeps none
    # for a consumer that was not there yet)
    assert summary["frames"] == summary["frames_published"] >= len(frames) > 1000
    assert summary["dropped"] == 0
    assert np.all(np.diff(stamps) > 0)
    assert len(frames) <= 3 * 1000 + 10  # a 10 ms block at most past the end, never a second more
    assert summary["duration_s"] <= 3.0 + 1e-9
