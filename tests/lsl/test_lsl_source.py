"""``LslSource`` against independent outlets: states, stats, reconnection, and the loopback rule."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from devices.lsl_source import LslSource
from devices.types import SourceState
from tests.lsl.conftest import ROOT, lsl_env, start_outlet
from tests.lsl.pvdf_outlet import pattern


def _wait(source: LslSource, state: SourceState, timeout: float, frames: list) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        block = source.read(0.02)
        if block is not None:
            frames.append(block)
        if source.state is state:
            return time.monotonic() - t0
    raise AssertionError(f"not {state.value} after {timeout} s (state {source.state.value}, "
                         f"error {source.error})")


def test_states_from_connecting_to_stalled_gone_and_back(stream_name, stop_procs):
    name = stream_name
    source = LslSource(name)
    blocks: list = []
    source.start()
    try:
        assert source.state is SourceState.CONNECTING
        time.sleep(1.0)
        assert source.state is SourceState.CONNECTING  # nothing of that name yet
        first = start_outlet(name, 4, 2, 500.0, seconds=6.0, fault="stall")
        stop_procs.append(first)
        _wait(source, SourceState.STREAMING, 15, blocks)
        assert source.info.shape == (4, 2, 2) and source.info.device_id == "independent-outlet"
        _wait(source, SourceState.STALLED, 5, blocks)  # the outlet is silent from 3 s to 4 s
        _wait(source, SourceState.STREAMING, 5, blocks)
        _wait(source, SourceState.DISCONNECTED, 10, blocks)  # the outlet's process ended
        assert source.stats.reconnects == 0
        stop_procs.append(start_outlet(name, 4, 2, 500.0, seconds=20.0))
        _wait(source, SourceState.STREAMING, 15, blocks)
        assert source.stats.reconnects == 1
    finally:
        source.stop()
    blocks.append(source.read(0.0))  # what arrived after the last read
    assert source.state is SourceState.STOPPED
    states = [c.state for c in source.state_changes()]
    pairs = set(zip(states, states[1:], strict=False))
    assert (SourceState.STREAMING, SourceState.STALLED) in pairs, states
    assert (SourceState.STALLED, SourceState.STREAMING) in pairs, states
    # the outlet falls silent, then its process ends; back, it connects and streams again
    assert (SourceState.STALLED, SourceState.DISCONNECTED) in pairs, states
    assert (SourceState.DISCONNECTED, SourceState.CONNECTING) in pairs, states
    blocks = [b for b in blocks if b is not None]
    frames = sum(len(b) for b in blocks)
    assert frames == source.stats.frames and source.stats.dropped == 0
    # each block is the pattern the outlet sent, in order, its LSL stamps as device time
    for b in blocks:
        k0 = next(k for k in range(int(b.counts[0, 0, 0, 0]) + 1000, 100_000, 2000)
                  if np.array_equal(pattern(k, 1, 4, 2), b.counts[:1]))
        assert np.array_equal(b.counts, pattern(k0, len(b), 4, 2))
        assert np.all(np.diff(b.device_time_us.astype(np.int64)) > 0)


def test_a_full_queue_drops_the_oldest_and_counts_them(stream_name, stop_procs):
    name = stream_name
    stop_procs.append(start_outlet(name, 2, 2, 2000.0, seconds=20.0))
    source = LslSource(name, max_queued_frames=500)
    source.start()
    try:
        t0 = time.monotonic()
        while source.state is not SourceState.STREAMING and time.monotonic() - t0 < 15:
            time.sleep(0.05)
        time.sleep(1.0)  # nobody reads: 2000 frames arrive, at most ~500 stay queued
        block = source.read(0.0)
    finally:
        source.stop()
    stats = source.stats
    assert stats.dropped > 0
    assert len(block) <= 500 + 200
    assert stats.frames >= stats.dropped + len(block)


@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is installed by .ci/setup --test")
def test_lsl_sends_only_to_loopback(tmp_path, stream_name, stop_procs):
    """Every connect/sendto/sendmsg of a publisher and a recorder goes to 127.0.0.0/8."""
    name = stream_name
    traces = []
    procs = []
    for role, args in (
            ("stream", ["stream", "--source", "sim:liver-with-tumour", "--raw", "--duration", "4"]),
            ("record", ["record", "--source", f"lsl:{name}", "--out", str(tmp_path / "r.mcap"),
                        "--duration", "1"])):
        trace = tmp_path / f"{role}.trace"
        traces.append(trace)
        procs.append(subprocess.Popen(
            ["strace", "-f", "-qq", "-e", "trace=connect,sendto,sendmsg,sendmmsg", "-o",
             str(trace), sys.executable, "-m", "app", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=lsl_env()))
        if role == "stream":
            stop_procs.append(procs[-1])
            # long enough for a recorder that starts slowly under strace on a busy machine
            stop_procs.append(start_outlet(name, 2, 2, 200.0, seconds=60.0))
    stop_procs.extend(procs)
    for p in procs:
        _, err = p.communicate(timeout=90)
        assert p.returncode == 0, err
    inet = re.compile(r'inet_addr\("([0-9.]+)"\)|inet_pton\(AF_INET6, "([^"]+)"')
    seen = set()
    for trace in traces:
        for line in trace.read_text().splitlines():
            if "AF_INET" not in line:
                continue
            for m in inet.finditer(line):
                seen.add(m.group(1) or m.group(2))
    assert seen, "strace saw no network traffic at all (did the test run?)"
    assert all(a.startswith("127.") for a in seen), seen
