"""A sensor relayed over LSL reads as the sensor does: the same counts, directly and relayed.

A simulated grasp over the liver's tumour (jaw gaps included, as a jaw encoder reports them) is
replayed into a publisher's raw frames stream, read back by an ``lsl:`` source and recorded, all
in this process; the relayed log must hold the same frames and jaw gaps, and ``analyze`` must give
the same reading taxel by taxel. Without the jaw-gap channels the relayed log had no jaw track and
read with the assumed thickness instead of the measured one (docs/lsl.md has the numbers).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from app.lsl_publish import LslPublisher
from app.recording import start_recording
from app.session import Session
from devices.log import open_recording
from devices.lsl_source import LslSource
from devices.types import SourceState
from sim.analysis import analyze_recording
from sim.pipeline_files import PipelineFiles
from sim.replay import ReplaySource

ROOT = Path(__file__).resolve().parents[2]


def test_a_relayed_sensor_reads_as_the_sensor_does(tmp_path, stream_name):
    direct = tmp_path / "direct.mcap"
    proc = subprocess.run([sys.executable, "-m", "app", "simulate", "--tissue", "liver-with-tumour",
                           "--position-mm", "20", "12", "--duration", "3", "--out", str(direct)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    replay = ReplaySource(direct, paused=True)
    files = PipelineFiles.of_log(replay.recording)
    sender = Session(replay, lambda _info: files.pipeline(), files=files)
    publisher = LslPublisher(raw=True, frames_name=stream_name, source_label=f"relay-{stream_name}")
    sender.start_publishing(publisher)
    publisher.prepare(replay.info, 40.0)
    receiver = Session(LslSource(stream_name), files.pipeline, files=files)
    relayed = tmp_path / "relayed.mcap"
    receiver.start_recording(start_recording(receiver, files, path=relayed))
    receiver.start()
    try:
        deadline = time.monotonic() + 30
        while not publisher._frames.have_consumers():  # noqa: SLF001 - connected before the replay plays
            receiver.poll(0.05)
            assert time.monotonic() < deadline, "the lsl: source never subscribed"
        sender.start()
        replay.resume()
        while sender.state is not SourceState.STOPPED or receiver.frames_read < sender.frames_read:
            sender.poll(0.01)
            receiver.poll(0.01)
            assert time.monotonic() < deadline + 30, (sender.frames_read, receiver.frames_read)
    finally:
        sender.stop()
        receiver.stop()
    with open_recording(direct) as a, open_recording(relayed) as b:
        sent, got = a.read(), b.read()
        assert len(got) == len(sent) == 3000
        assert np.array_equal(got.counts, sent.counts)
        assert got.jaw_gap_mm is not None and sent.jaw_gap_mm is not None
        np.testing.assert_array_equal(np.round(got.jaw_gap_mm * 1000), np.round(sent.jaw_gap_mm * 1000))
        first, second = analyze_recording(a), analyze_recording(b)
    assert second["taxels"] == first["taxels"]  # the same reading, taxel by taxel, to the last digit
    assert second["thickness"] == first["thickness"] and first["thickness"]["measured"]
    stiff = [t for t in first["taxels"] if t["modulus_kpa"] and t["modulus_kpa"] > 20]
    assert stiff, "the jaw is over the tumour: some taxels read it"
