"""What recording a tracker's poses costs: a log written with and without them, and reading them back.

    python -m benchmarks.bench_poses [--seconds S] [--repeats N]   (or python -m benchmarks.run poses)

Baselines, run side by side (interleaved, repeated) in this process on the same data:
- writing: S s of a 16 x 8 sensor at 1 kHz in blocks of 10 frames, flushed every
  0.1 s as the recorder does, without poses; against the same with a 60 Hz
  tracker's poses written as they would arrive (one per 16.7 ms, with a jaw angle);
- reading: ``Recording.poses`` of that log (every pose decoded) against
  ``Recording.read()`` (every frame decoded) and ``Recording.events``;
- the nearest pose of every window (40 a second) by ``PoseTrack.nearest``.
Prints medians and their ratios; the file sizes too.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RATE_HZ = 1000.0
BLOCK = 10
POSE_HZ = 60.0


def write_log(path: Path, seconds: float, with_poses: bool) -> float:
    from devices.emulator import default_info
    from devices.log import LogWriter
    from devices.poses import PoseSample
    from devices.types import FrameBlock

    info = default_info()
    rng = np.random.default_rng(1)
    # distinct noisy blocks (100 of them: more than a chunk), so compression sees a sensor's noise
    variants = rng.integers(-300, 300, (100, BLOCK, info.rows, info.cols, info.films)).astype(np.int16)
    n_blocks = int(seconds * RATE_HZ / BLOCK)
    # the tracker's poses, made before the clock starts: what is timed is the writer's work
    pose_times = np.arange(0.0, seconds, 1.0 / POSE_HZ)
    poses = []
    for a in pose_times:
        m = np.eye(4)
        m[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
        m[:3, 3] = (a, 2 * a, 3.0)
        poses.append(PoseSample(100.0 + a + 0.003, "ToolToReference", m, 1.7e9 + a, 10.0))
    blocks = [FrameBlock(info, variants[i % 100], np.arange(i * BLOCK, (i + 1) * BLOCK).astype(np.uint32),
                         (np.arange(i * BLOCK, (i + 1) * BLOCK) * 1000).astype(np.uint64),
                         np.full(BLOCK, 100.0 + ((i + 1) * BLOCK - 1) / RATE_HZ + 0.002)) for i in range(n_blocks)]
    # each block's poses: those that arrived before its last frame did
    cut = np.searchsorted(pose_times, [((i + 1) * BLOCK - 1) / RATE_HZ for i in range(n_blocks)], side="right")
    t0 = time.perf_counter()
    with LogWriter(path, info, fsync=False) as w:
        done = 0
        for i, blk in enumerate(blocks):
            w.write_block(blk)
            if with_poses and cut[i] > done:
                w.write_poses(poses[done:cut[i]], "igtl:bench")
                done = int(cut[i])
            if (i + 1) % (100 // BLOCK) == 0:
                w.flush()
    return time.perf_counter() - t0


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    from devices.log import open_recording

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv if argv is not None else [])
    plain, posed = [], []
    read_poses, read_frames, read_events, nearest = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            a, b = Path(tmp) / f"plain{r}.mcap", Path(tmp) / f"posed{r}.mcap"
            plain.append(write_log(a, args.seconds, False))
            posed.append(write_log(b, args.seconds, True))
            with open_recording(b) as rec:
                read_frames.append(timed(rec.read))
            with open_recording(b) as rec:
                read_events.append(timed(lambda rec=rec: rec.events))
            with open_recording(b) as rec:
                read_poses.append(timed(lambda rec=rec: rec.poses))
                track = rec.poses
                windows = np.arange(0.0, args.seconds, 0.025)
                nearest.append(timed(lambda track=track, windows=windows: [track.nearest(float(t), 0.1)
                                                                           for t in windows]))
            size_a, size_b = a.stat().st_size, b.stat().st_size
            n_poses = len(track)
    med = statistics.median
    print(f"{args.seconds:g} s at {RATE_HZ:g} Hz, {n_poses} poses at {POSE_HZ:g} Hz, {args.repeats} repeats (medians)")
    print(f"write without poses {med(plain):.3f} s, with poses {med(posed):.3f} s: ratio {med(posed) / med(plain):.3f}")
    print(f"file without poses {size_a / 1e6:.2f} MB, with {size_b / 1e6:.2f} MB: ratio {size_b / size_a:.3f} "
          f"({(size_b - size_a) / n_poses:.0f} bytes a pose)")
    print(f"read: poses {med(read_poses):.3f} s, frames {med(read_frames):.3f} s, events {med(read_events):.3f} s: "
          f"poses / frames {med(read_poses) / med(read_frames):.3f}")
    print(f"nearest pose of {len(windows)} windows {med(nearest) * 1e3:.1f} ms "
          f"({med(nearest) / len(windows) * 1e6:.1f} us each)")


if __name__ == "__main__":
    main(sys.argv[1:])
