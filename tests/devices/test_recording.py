"""Recording format, reader, recovery and recorder, on real files."""

from __future__ import annotations

import errno
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from devices.errors import FileFormatError
from devices.log import (
    CALIBRATION_ATTACHMENT,
    DEVICE_ATTACHMENT,
    LogWriter,
    Recorder,
    default_recording_path,
    open_recording,
    software_version,
)
from devices.types import FrameBlock, SourceState
from tests.recording_util import (
    INFO,
    PacedSource,
    expected_frames,
    pump,
    synthetic_block,
    write_log,
)

ROOT = Path(__file__).resolve().parents[2]


def assert_same_frames(a: FrameBlock, b: FrameBlock) -> None:
    assert a.info == b.info
    assert a.counts.dtype == b.counts.dtype == np.int16
    assert np.array_equal(a.counts, b.counts)
    assert np.array_equal(a.seq, b.seq)
    assert np.array_equal(a.device_time_us, b.device_time_us)
    assert np.array_equal(a.host_time_s, b.host_time_s)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "small.mcap"
    block = synthetic_block(3000, gap_at=2000, gap_frames=25)
    write_log(path, block, chop=41, attachments={
        DEVICE_ATTACHMENT: ("application/toml", b"[device]\nid = 'x'\n"),
        CALIBRATION_ATTACHMENT: ("application/json", b'{"curve": []}')})
    return path, block


# ---- round trip and contents

@pytest.mark.parametrize("chop", [1, 7, 250, 3000])
def test_round_trip_is_bit_exact(tmp_path, chop):
    block = synthetic_block(3000, seed=chop, gap_at=1234, gap_frames=3)
    path = tmp_path / "rt.mcap"
    write_log(path, block, chop=chop)
    with open_recording(path) as rec:
        assert rec.complete and rec.frames == 3000 and rec.integrity().intact
        assert rec.info == INFO
        assert_same_frames(rec.read(), block)


def test_device_attachments_gaps_and_events(small_log):
    path, block = small_log
    with open_recording(path) as rec:
        assert rec.info == INFO
        assert rec.attachments[DEVICE_ATTACHMENT].data == b"[device]\nid = 'x'\n"
        assert rec.attachments[CALIBRATION_ATTACHMENT].media_type == "application/json"
        assert rec.attachments[CALIBRATION_ATTACHMENT].data == b'{"curve": []}'
        assert rec.frames == 3000
        assert rec.duration_s == pytest.approx(3.025)
        assert rec.gap_count == 1 and rec.missing_frames == 25
        assert rec.gaps[0].start_s == pytest.approx(2.0)
        assert rec.gaps[0].duration_s == pytest.approx(0.025)
        assert rec.recording_meta["software_version"] == software_version()


def test_events_markers_alerts_and_json_safe(tmp_path):
    path = tmp_path / "ev.mcap"
    block = synthetic_block(500)
    with LogWriter(path, INFO) as w:
        w.write_event("marker", "before the first frame")
        w.write_block(block.slice(0, 250))
        w.write_event("alert", "over force", alert="overforce", value=float("nan"), taxels=[[1, 2]])
        w.write_block(block.slice(250, 500))
        w.write_event("marker", "end")
    with open_recording(path) as rec:
        kinds = [(e.kind, e.text) for e in rec.events]
        assert kinds == [("marker", "before the first frame"), ("alert", "over force"),
                         ("marker", "end")]
        assert rec.events[0].time_s == 0.0
        alert = rec.events[1]
        assert alert.data["value"] is None and alert.data["taxels"] == [[1, 2]]
        assert 0.2 <= alert.time_s <= 1.3
        assert [e.time_s for e in rec.events] == sorted(e.time_s for e in rec.events)


def test_events_before_the_first_frame_keep_a_long_first_block_in_order(tmp_path):
    """A first block spanning several chunks (simulate as fast as possible hands over 1.4 s at once):
    the events written before it must not land in a later chunk, or the reader's chunk order
    (by start time) put that chunk before earlier frames and replay/analysis read them out of order."""
    path = tmp_path / "long-first.mcap"
    block = synthetic_block(2850)  # 29 messages, 2 a chunk: the last chunk is open for the event
    with LogWriter(path, INFO, chunk_size=64 * 1024) as w:
        w.write_event("simulation", "before any frame")
        w.write_block(block)
    with open_recording(path) as rec:
        assert rec.chunk_count >= 4
        assert_same_frames(rec.read(), block)
        t = np.concatenate([ts for _b, ts in rec.blocks()])
        assert np.all(np.diff(t) > 0)
        assert [(e.kind, e.time_s) for e in rec.events] == [("simulation", 0.0)]


def test_the_index_read_from_the_summary_is_what_the_mcap_library_reads(tmp_path):
    """``read_index`` unpacks the chunk indexes itself (a ChunkTable, not an object a chunk): each
    chunk's offset, length and times must be the mcap library's, and the chunks it says hold no
    event must be exactly those whose index names no events channel (a wrong field offset or a
    flag inverted fails here, as the events would then be missed or every chunk decoded)."""
    from mcap.reader import SeekingReader

    path = tmp_path / "indexed.mcap"
    block = synthetic_block(3000)
    with LogWriter(path, INFO, chunk_size=64 * 1024) as w:
        for a in range(0, 3000, 100):
            w.write_block(block.slice(a, a + 100))
            if a in (700, 2200):
                w.write_event("marker", f"at {a}")
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
    events = {cid for cid, ch in summary.channels.items() if ch.topic == "/palpate/events"}
    theirs = sorted((ci.message_start_time, ci.chunk_start_offset, ci.chunk_length, ci.message_end_time,
                     bool(events & set(ci.message_index_offsets))) for ci in summary.chunk_indexes)
    with open_recording(path) as rec:
        ours = sorted((c.start_ns, c.offset, c.length, c.end_ns, c.has_events) for c in rec.index.chunks)
        assert len(ours) >= 8 and ours == theirs
        assert 1 <= sum(c[4] for c in ours) < len(ours)  # the events are in some chunks, not all
        assert [e.text for e in rec.events] == ["at 700", "at 2200"]
        assert_same_frames(rec.read(), block)
        starts = np.array([c.start_ns for c in rec.index.chunks], np.int64)
        assert np.array_equal(rec.chunk_start_s, (np.sort(starts) - rec.first_ns) / 1e9)


def test_device_clock_reset_keeps_timeline_monotonic(tmp_path):
    a = synthetic_block(300)
    b = synthetic_block(300, seed=1)  # device restarted: seq and device time start at 0 again
    b = FrameBlock(INFO, b.counts, b.seq, b.device_time_us, b.host_time_s + 0.5)
    path = tmp_path / "reset.mcap"
    with LogWriter(path, INFO) as w:
        w.write_block(a)
        w.write_block(b)
    with open_recording(path) as rec:
        got = rec.read()
        assert_same_frames(got, FrameBlock.concatenate([a, b]))
        t = np.concatenate([ts for _b, ts in rec.blocks()])
        assert np.all(np.diff(t) > 0)
        assert rec.gap_count == 1


def test_reads_back_with_the_mcap_library_and_no_palpate_code(small_log):
    """The format is open: decode the frames with mcap + struct + numpy only."""
    path, block = small_log
    from mcap.reader import make_reader

    counts, seqs = [], []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == {"/palpate/frames", "/palpate/events"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        rows, cols = int(meta["palpate.device"]["rows"]), int(meta["palpate.device"]["cols"])
        for schema, channel, message in reader.iter_messages(topics=["/palpate/frames"]):
            assert channel.message_encoding == "ros1" and schema.encoding == "ros1msg"
            assert b"int16[] counts" in schema.data
            data = message.data
            r, c, ch, n = struct.unpack_from("<HHHI", data, 0)
            off = 10
            seqs.append(np.frombuffer(data, "<u4", n, off))
            off += 4 * n
            (n2,) = struct.unpack_from("<I", data, off)
            off += 4 + 8 * n2
            (n3,) = struct.unpack_from("<I", data, off)
            off += 4 + 8 * n3
            (m,) = struct.unpack_from("<I", data, off)
            counts.append(np.frombuffer(data, "<i2", m, off + 4).reshape(n, r, c, ch))
            off += 4 + 2 * m
            (n_lsl,) = struct.unpack_from("<I", data, off)  # format 2: LSL times (none here)
            (n_jaw,) = struct.unpack_from("<I", data, off + 4)  # format 3: jaw gaps (none here)
            assert (r, c, ch) == (rows, cols, 2) and n_lsl == n_jaw == 0 and off + 8 == len(data)
        assert {a.name for a in reader.iter_attachments()} == {DEVICE_ATTACHMENT, CALIBRATION_ATTACHMENT}
    assert np.array_equal(np.concatenate(counts), block.counts)
    assert np.array_equal(np.concatenate(seqs), block.seq)


def test_an_interrupt_while_a_record_is_read_leaves_the_log_as_the_exception_it_was(small_log):
    """Ctrl-C (or SIGTERM as a KeyboardInterrupt) lands while a view of the mapped file is alive:
    closing the log on the way out must not replace the interrupt with a BufferError."""
    path, _ = small_log
    with pytest.raises(KeyboardInterrupt):
        with open_recording(path) as rec:
            view = memoryview(rec._mm)[:16]  # as a record being parsed holds one
            assert bytes(view[:1])
            raise KeyboardInterrupt
    rec.close()  # again: nothing left to close
    with open_recording(path) as again:  # the file itself is as it was
        assert len(again.chunk(0).block) > 0


class _NoMap:
    """Stands for the file's map once the log is open: any read through it fails the test."""

    def __getitem__(self, key):
        raise AssertionError("a chunk or the CRC pass was read through the map")

    def __len__(self):
        raise AssertionError("a chunk or the CRC pass was read through the map")

    def close(self):
        pass


def test_chunks_and_the_crc_pass_are_read_from_the_file_not_the_map(small_log):
    """A 10-hour analysis held up to 185 MB of the log's pages read through the map (madvise does
    not drop the large folios mapped around a fault). Once open, frames, events, poses and the
    integrity check read the file: a read through the map fails here."""
    path, block = small_log
    with open_recording(path) as rec:
        rec._mm, mm = _NoMap(), rec._mm
        try:
            assert_same_frames(rec.read(), block)
            assert rec.events is not None and len(rec.poses) == 0
            check = rec.integrity()
            assert check.intact and check.lost_frames == 0
        finally:
            rec._mm = mm


# ---- bad files

def test_missing_empty_and_not_mcap_files_are_one_line_errors(tmp_path):
    with pytest.raises(FileFormatError, match="no such recording"):
        open_recording(tmp_path / "nope.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty.mcap: empty file"):
        open_recording(tmp_path / "empty.mcap")
    (tmp_path / "text.mcap").write_text("hello, I am not a recording\n" * 10)
    with pytest.raises(FileFormatError, match="not an MCAP"):
        open_recording(tmp_path / "text.mcap")


def test_truncation_anywhere_recovers_a_prefix_or_says_why(small_log, tmp_path):
    path, block = small_log
    data = path.read_bytes()
    cuts = sorted({*range(0, 400, 7), *np.linspace(400, len(data) - 1, 60).astype(int).tolist()})
    recovered = []
    for cut in cuts:
        p = tmp_path / "cut.mcap"
        p.write_bytes(data[:cut])
        try:
            rec = open_recording(p)
        except FileFormatError as exc:
            assert "cut.mcap" in str(exc) and "\n" not in str(exc)
            continue
        with rec:
            check = rec.integrity()
            assert not check.intact and check.frames == rec.frames
            if rec.complete:  # cut after the writer's summary: every frame is there
                assert rec.frames == len(block) and check.lost_frames == 0
            got = rec.read()
            if rec.frames:
                assert_same_frames(got, block.slice(0, rec.frames))
            recovered.append((cut, rec.frames))
    # frames come back monotonically with the cut point, and most of the file is recovered
    frames = [f for _c, f in recovered]
    assert frames == sorted(frames)
    assert frames[-1] >= len(block) - 200


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
                      min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.floats(0.01, 1)))
def test_fuzzed_logs_give_a_clear_error_or_a_recovery(small_log, tmp_path, flips, cut):
    path, _block = small_log
    data = bytearray(path.read_bytes())
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    if cut is not None:
        data = data[: max(int(cut * len(data)), 1)]
    p = tmp_path / "fuzz.mcap"
    p.write_bytes(bytes(data))
    try:
        rec = open_recording(p)
    except FileFormatError as exc:
        assert "fuzz.mcap" in str(exc)
        return
    with rec:
        total = sum(len(b) for b, _t in rec.blocks())
        assert total <= rec.frames + 3000
        check = rec.integrity()
        assert check.frames + check.lost_frames <= 3000 or not check.lost_frames_exact
        _ = rec.events


# ---- crash safety

CRASH_SCRIPT = textwrap.dedent("""
    import sys, time
    from devices.log import Recorder
    from tests.recording_util import PacedSource, pump
    src = PacedSource()
    src.start()
    rec = Recorder(sys.argv[1], label="crash")
    rec.start(src.info)
    pump(src, rec)
    print(time.time() - (time.monotonic() - src.t0), flush=True)
    time.sleep(60)
""")


def test_kill_9_mid_stream_loses_at_most_250_ms(tmp_path):
    path = tmp_path / "crash.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", CRASH_SCRIPT, str(path)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, text=True)
    try:
        t0_wall = float(proc.stdout.readline())
        time.sleep(1.5)
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    made = int((killed_at - t0_wall) * INFO.sample_rate_hz)
    with open_recording(path) as rec:
        assert not rec.complete
        assert not rec.integrity().intact and not rec.integrity().closed
        assert rec.frames >= made - 250, (rec.frames, made)
        got = rec.read()
        k = np.arange(rec.frames)
        assert np.array_equal(got.counts, expected_frames(k).counts)
        assert rec.gap_count == 0


# ---- recorder

def test_recorder_markers_and_state_beside_a_source(tmp_path):
    src = PacedSource()
    src.start()
    rec = Recorder(tmp_path / "pull.mcap", label="pull")
    rec.start()
    pump(src, rec)
    time.sleep(0.3)
    rec.log_event("state", "streaming", state="streaming")
    rec.mark("probe on tissue")
    time.sleep(0.3)
    result = rec.stop()
    assert result.error is None and result.created and result.frames > 300
    assert rec.stop() is result
    with open_recording(result.path) as log:
        assert log.complete and log.frames == result.frames
        assert_same_frames(log.read(), expected_frames(np.arange(log.frames), t0=src.t0))
        kinds = [(e.kind, e.text) for e in log.events]
        assert ("state", "streaming") in kinds and ("marker", "probe on tissue") in kinds


def test_recorder_push_mode_records_exactly_what_was_submitted(tmp_path):
    """The window's way: it reads the source itself and hands the recorder what it read."""
    src = PacedSource()
    src.start()
    rec = Recorder(tmp_path / "push.mcap")
    rec.start(info=src.info)
    got = []
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        b = src.read(0.02)
        if b is not None:
            got.append(b)
            assert rec.submit(b)
    rec.log_event("alert", "grasp force 9.1 N, above the 8 N limit", alert="overforce",
                  state="raised", t_s=0.25, taxels=[[3, 4]], value=9.1)
    rec.log_event("state", "no valid packet for 250 ms", state="stalled")
    result = rec.stop()
    assert result.error is None and result.frames == sum(len(b) for b in got)
    with open_recording(result.path) as log:
        assert_same_frames(log.read(), FrameBlock.concatenate(got))
        alert = [e for e in log.events if e.kind == "alert"][0]
        assert alert.data["alert"] == "overforce" and alert.data["taxels"] == [[3, 4]]
        states = [(e.data["state"], e.text) for e in log.events if e.kind == "state"]
        assert states == [("stalled", "no valid packet for 250 ms")]


def test_push_mode_stores_the_link_statistics_it_is_given(tmp_path):
    """``palpate record`` reads the source itself: the link's losses it saw are the log's, not zeros
    beside a log whose frames have gaps."""
    from devices.types import SourceStats

    rec = Recorder(tmp_path / "push.mcap")
    rec.start(info=INFO)
    assert rec.submit(synthetic_block(50))
    result = rec.stop(reason="duration reached", stats=SourceStats(50, corrupt=2, dropped=7, reconnects=1,
                                                                     skipped_before_hello=3))
    with open_recording(result.path) as log:
        assert (log.stats.corrupt, log.stats.dropped, log.stats.reconnects, log.stats.skipped_before_hello) \
            == (2, 7, 1, 3)


class _FullDisk:
    """A real file that fails like a full disk after ``limit`` bytes."""

    def __init__(self, path, limit):
        self._f = open(path, "wb")  # noqa: SIM115
        self._limit = limit

    def write(self, data):
        if self._f.tell() + len(data) > self._limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._f.write(data)

    def tell(self):
        return self._f.tell()

    def flush(self):
        self._f.flush()

    def fileno(self):
        return self._f.fileno()

    def close(self):
        self._f.close()


def test_full_disk_stops_cleanly_reports_and_keeps_what_was_written(tmp_path):
    errors = []
    path = tmp_path / "full.mcap"
    rec = Recorder(path, on_error=errors.append)
    rec._stream_factory = lambda p: _FullDisk(p, 30_000)
    src = PacedSource()
    src.start()
    rec.start()
    pump(src, rec)
    deadline = time.monotonic() + 10
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.02)
    result = rec.stop()
    assert result.error is not None and "No space left on device" in result.error
    assert str(path) in result.error and "\n" not in result.error
    assert errors == [result.error]
    assert not rec.running and not rec.submit(src.read() or expected_frames(np.arange(1)))
    with open_recording(path) as log:
        assert not log.complete and log.frames > 100 and log.frames >= result.frames
        assert_same_frames(log.read(), expected_frames(np.arange(log.frames), t0=src.t0))


FSIZE_SCRIPT = textwrap.dedent("""
    import resource, signal, sys, time
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))
    from devices.log import Recorder
    from tests.recording_util import PacedSource, pump
    src = PacedSource(); src.start()
    rec = Recorder(sys.argv[1]); rec.start(); pump(src, rec)
    while rec.error is None: time.sleep(0.02)
    r = rec.stop()
    print(r.frames); print(r.error)
""")


def test_file_size_limit_is_a_real_write_error_with_a_clean_stop(tmp_path):
    path = tmp_path / "limit.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", FSIZE_SCRIPT, str(path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    frames_line, error_line = proc.stdout.strip().splitlines()
    assert "File too large" in error_line and "limit.mcap" in error_line
    with open_recording(path) as log:
        # at least what the recorder had flushed; maybe one chunk more (its index write failed)
        assert not log.complete and 0 < int(frames_line) <= log.frames <= int(frames_line) + 2000


def test_default_path_is_readable_and_in_the_user_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    from datetime import datetime

    p = default_recording_path("palpate sim", now=datetime(2026, 12, 13, 14, 5, 2))
    assert p.name == "2026-12-13_14-05-02_palpate-sim.mcap"
    assert str(tmp_path / "xdg") in str(p)
    p.parent.mkdir(parents=True)
    p.write_bytes(b"")
    assert default_recording_path("palpate sim", now=datetime(2026, 12, 13, 14, 5, 2)).name == \
        "2026-12-13_14-05-02_palpate-sim-2.mcap"


def test_recorder_without_frames_writes_nothing_and_says_so(tmp_path):
    rec = Recorder(tmp_path / "none.mcap")
    rec.start()
    result = rec.stop()
    assert result.frames == 0 and not result.created and result.error is None


def test_log_json_metadata_is_plain_strings(small_log):
    path, _ = small_log
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["palpate.recording"]["format"] == "palpate-recording"
    assert json.loads(meta["palpate.summary"]["gaps"])[0]["missing_frames"] == 25
    assert SourceState.STREAMING.value == "streaming"


def test_another_device_mid_recording_ends_the_log_cleanly(tmp_path):
    from devices.types import DeviceInfo

    other = DeviceInfo(8, 8, 1000.0, (1e-4, 1e-4), 2.0, "other")
    rec = Recorder(tmp_path / "switch.mcap")
    rec.start(info=INFO)
    first = synthetic_block(300)
    rec.submit(first)
    rec.submit(synthetic_block(10, info=other))
    deadline = time.monotonic() + 5
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    result = rec.stop()
    assert "does not match" in result.error and "switch.mcap" in result.error
    assert result.frames == 300
    with open_recording(result.path) as log:
        assert log.complete and log.frames == 300
        assert_same_frames(log.read(), first)


class _StuckThenBroken(_FullDisk):
    """A file whose first frame write waits for ``release``, then fails (a disk that hangs, then dies)."""

    def __init__(self, path, release):
        super().__init__(path, 1 << 30)
        self._release = release
        self._writes = 0

    def write(self, data):
        self._writes += 1
        if self._writes > 3:  # past the header: the first chunk
            self._release.wait(10)
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return super().write(data)

    def flush(self):
        if self._writes > 3:
            self._release.wait(10)
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        super().flush()


def test_stop_returns_after_a_write_error_with_a_full_queue(tmp_path):
    import threading

    release = threading.Event()
    rec = Recorder(tmp_path / "stuck.mcap", max_queue_blocks=2)
    rec._stream_factory = lambda p: _StuckThenBroken(p, release)
    rec.start(info=INFO)
    queued = [rec.submit(synthetic_block(10, first=k * 10)) for k in range(20)]
    assert queued.count(False) > 0  # the queue filled while the worker was stuck
    release.set()
    deadline = time.monotonic() + 10
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.error is not None
    done = []
    stopper = threading.Thread(target=lambda: done.append(rec.stop(timeout=5)), daemon=True)
    stopper.start()
    stopper.join(10)
    assert done, "Recorder.stop() hung on the full queue of a failed worker"
    assert done[0].error is not None
