"""Recording throughput and CPU share, and open/seek on a one-hour log, against a plain file.

    python -m benchmarks.bench_recording [--hours H]   (or python -m benchmarks.run recording)

Baselines, run side by side in the same process on the same data:
- writing: the same int16 counts written raw to a plain file, with the same
  block size and the same flush + fsync every 0.1 s of data;
- open: opening the plain file of the one-hour counts and mapping it (np.memmap);
- seek: reading the 100 frames at a random time from that plain file (an offset
  computation and one read), against ReplaySource.seek + step + read;
- recovery: opening the one-hour log cut short (no footer, a torn last chunk),
  which scans and decodes every chunk, against the same memmap.

The one-hour log (1 h x 1 kHz x 16 x 8 x 2 int16 = 1.84 GB of counts, plus as
much again for the plain file) is written to a temporary directory with one
chunk per 0.1 s of data, as a real-time recording makes it, then deleted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RATE_HZ = 1000.0
BLOCK_FRAMES = 33  # what a 30 Hz GUI poll hands over at 1 kHz
FLUSH_FRAMES = 100  # 0.1 s of data: the recorder's flush interval


def _info():
    from devices.emulator import default_info

    return default_info(16, 8, RATE_HZ)


def _data(n: int, seed: int = 0):
    """n frames of the emulator's synthetic tissue (noise included: realistic entropy)."""
    from devices.emulator import SyntheticGenerator

    return SyntheticGenerator(_info(), seed=seed).generate(n)


def _block(counts, first: int):
    from devices.types import FrameBlock

    n = counts.shape[0]
    k = np.arange(first, first + n, dtype=np.int64)
    return FrameBlock(_info(), counts, (k % 2**32).astype(np.uint32),
                      (k * 1000).astype(np.uint64), k / RATE_HZ)


def _write_log(path: Path, counts, repeats: int, fsync: bool, block_frames: int) -> None:
    from devices.log import LogWriter

    n = counts.shape[0]
    blocks = [_block(counts[a:a + block_frames], a) for a in range(0, n, block_frames)]
    with LogWriter(path, _info(), fsync=fsync, flush_interval_s=0.25) as w:
        done = 0
        next_flush = FLUSH_FRAMES
        for r in range(repeats):
            for b in blocks:
                if r:
                    b = _block(b.counts, int(b.seq[0]) + r * n)
                w.write_block(b)
                done += len(b)
                if done >= next_flush:
                    w.flush()
                    next_flush = done + FLUSH_FRAMES


def _write_plain(path: Path, counts, repeats: int, fsync: bool, block_frames: int) -> None:
    n = counts.shape[0]
    pieces = [np.ascontiguousarray(counts[a:a + block_frames]) for a in range(0, n, block_frames)]
    with open(path, "wb") as f:
        done = 0
        next_flush = FLUSH_FRAMES
        for _r in range(repeats):
            for p in pieces:
                f.write(p.tobytes())
                done += p.shape[0]
                if done >= next_flush:
                    f.flush()
                    if fsync:
                        os.fsync(f.fileno())
                    next_flush = done + FLUSH_FRAMES


def _timed(fn) -> tuple[float, float]:
    """(wall s, CPU s of this process) of fn()."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def bench_write(tmp: Path) -> None:
    frames = 20_000
    counts = _data(frames)
    log, plain = tmp / "w.mcap", tmp / "w.raw"
    w_log, c_log = _timed(lambda: _write_log(log, counts, 1, True, BLOCK_FRAMES))
    w_raw, c_raw = _timed(lambda: _write_plain(plain, counts, 1, True, BLOCK_FRAMES))
    mb = counts.nbytes / 1e6
    print(f"record throughput (fsync every 0.1 s of data): {frames / w_log:,.0f} frames/s, "
          f"{mb / w_log:.1f} MB/s of counts (ratio {w_log / w_raw:.2f} vs plain file: "
          f"{frames / w_raw:,.0f} frames/s)")
    share_log = c_log / (frames / RATE_HZ)
    share_raw = c_raw / (frames / RATE_HZ)
    print(f"record CPU at 1 kHz 16x8: {share_log * 100:.2f} % of a core "
          f"(ratio {share_log / max(share_raw, 1e-12):.2f} vs plain file: {share_raw * 100:.2f} %)")
    print(f"record file size: {log.stat().st_size / frames:.0f} bytes/frame "
          f"(ratio {log.stat().st_size / plain.stat().st_size:.2f} vs plain counts: "
          f"{plain.stat().st_size / frames:.0f} bytes/frame)")
    log.unlink()
    plain.unlink()


def bench_realtime(tmp: Path, seconds: float = 3.0) -> None:
    """The Recorder recording a paced 1 kHz source for real, against the source alone."""
    from devices.log import Recorder
    from tests.recording_util import PacedSource, pump

    def run(record: bool) -> float:
        src = PacedSource(_info())
        src.start()
        rec = Recorder(tmp / "rt.mcap") if record else None
        c0 = time.process_time()
        if rec is not None:
            rec.start(src.info)
            pump(src, rec)  # the reading thread hands the recorder each block, as a session does
            time.sleep(seconds)
            result = rec.stop()
            assert result.error is None
        else:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                src.read(0.02)
        return (time.process_time() - c0) / seconds

    alone = run(False)
    recorded = run(True)
    print(f"Recorder real time 1 kHz 16x8 (incl. reading the source): "
          f"{recorded * 100:.1f} % of a core (ratio {recorded / max(alone, 1e-12):.2f} "
          f"vs reading the source without recording: {alone * 100:.1f} %)")
    (tmp / "rt.mcap").unlink(missing_ok=True)


def bench_hour(tmp: Path, hours: float) -> None:
    from devices.log import open_recording
    from sim.replay import ReplaySource

    seconds = hours * 3600.0
    base = 60_000  # one minute of distinct data, repeated (with fresh seq and times)
    repeats = max(int(round(seconds * RATE_HZ / base)), 1)
    frames = base * repeats
    counts = _data(base)
    log, plain = tmp / "hour.mcap", tmp / "hour.raw"
    w_log, _ = _timed(lambda: _write_log(log, counts, repeats, False, FLUSH_FRAMES))
    w_raw, _ = _timed(lambda: _write_plain(plain, counts, repeats, False, FLUSH_FRAMES))
    label = f"{frames / RATE_HZ / 3600:.2f} h log"
    print(f"{label}: {frames:,} frames, {log.stat().st_size / 1e9:.2f} GB written in {w_log:.1f} s "
          f"(ratio {w_log / w_raw:.2f} vs plain file {plain.stat().st_size / 1e9:.2f} GB in {w_raw:.1f} s)")

    def open_log():
        with open_recording(log) as rec:
            assert rec.complete and rec.frames == frames
            return rec.chunk_count

    def open_plain():
        m = np.memmap(plain, dtype="<i2", mode="r").reshape(-1, 16, 8, 2)
        assert m.shape[0] == frames
        del m

    t_open = min(_timed(open_log)[0] for _ in range(3))
    t_open_raw = min(_timed(open_plain)[0] for _ in range(3))
    chunks = open_log()
    print(f"{label} open: {t_open * 1000:.1f} ms for {chunks:,} chunks "
          f"(ratio {t_open / t_open_raw:.1f} vs memmap of the plain file: {t_open_raw * 1000:.2f} ms)")

    rng = np.random.default_rng(1)
    targets = rng.uniform(0, frames / RATE_HZ - 1, 300)
    with open_recording(log) as rec:
        src = ReplaySource(rec, paused=True)
        src.start()
        lat = []
        for t in targets:
            t0 = time.perf_counter()
            src.seek(float(t))
            src.step(1)
            b = src.read(1.0)
            lat.append(time.perf_counter() - t0)
            assert b is not None and abs(int(b.device_time_us[0]) / 1e6 - t) < 0.0011
        src.stop()
    frame_bytes = 16 * 8 * 2 * 2
    lat_raw = []
    with open(plain, "rb") as f:
        for t in targets:
            t0 = time.perf_counter()
            f.seek(int(np.ceil(t * RATE_HZ)) * frame_bytes)
            np.frombuffer(f.read(100 * frame_bytes), "<i2")
            lat_raw.append(time.perf_counter() - t0)
    lat, lat_raw = np.array(lat) * 1000, np.array(lat_raw) * 1000
    print(f"{label} seek (seek + step + read one frame, page cache warm): median "
          f"{np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms "
          f"(ratio {np.median(lat) / np.median(lat_raw):.1f} vs plain file read of 100 frames: "
          f"median {np.median(lat_raw):.3f} ms)")
    # a crash: cut the file in the middle of its last chunk (no index, no footer, a torn record)
    with open_recording(log) as rec:
        last = max(rec.index.chunks, key=lambda c: c.offset)
        last_off, last_len = last.offset, last.length
        t0 = time.perf_counter()
        check = rec.integrity()
        t_check = time.perf_counter() - t0
        assert check.intact
    print(f"{label} integrity check (one CRC pass over {log.stat().st_size / 1e9:.2f} GB): "
          f"{t_check:.2f} s (ratio {t_check / w_raw:.2f} vs writing the plain file)")
    with open(log, "r+b") as f:
        f.truncate(last_off + last_len // 2)
    t0 = time.perf_counter()
    with open_recording(log) as rec:
        recovered = rec.frames
        assert not rec.complete
    t_rec = time.perf_counter() - t0
    print(f"{label} recovery open (truncated): {t_rec:.2f} s, {recovered:,} of {frames:,} frames "
          f"(ratio {t_rec / t_open_raw:.0f} vs memmap of the plain file: {t_open_raw * 1000:.2f} ms)")
    log.unlink()
    plain.unlink()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0, help="length of the long log (default 1)")
    parser.add_argument("--dir", default=None, help="where to write the temporary logs")
    args = parser.parse_args(argv if argv is not None else [])
    with tempfile.TemporaryDirectory(prefix="palpate-bench-", dir=args.dir) as d:
        tmp = Path(d)
        bench_write(tmp)
        bench_realtime(tmp)
        bench_hour(tmp, args.hours)


if __name__ == "__main__":
    main(sys.argv[1:])
