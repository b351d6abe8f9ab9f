"""The health checks alone: the compiled core against the numpy statement it replaced, in the same run.

    python -m benchmarks.bench_health [--shapes 16x8,64x64] [--clock cpu]

The pipeline runs bench_scale's grasp (SECONDS of it) once per block size, and
every call it makes of ``HealthMonitor.update`` is kept with its arguments.
Those calls are then replayed, interleaved and best of REPEATS, through
``feedback.health.HealthMonitor`` (the compiled core, feedback/health_core.py)
and through ``tests.feedback.health_reference.ReferenceHealthMonitor`` (the same
checks as numpy array operations over a block's hops, the implementation
before), against one ``np.sum`` pass over the same counts. One line per shape
and block size:

    health RxC in N-frame blocks: compiled A ms per s of data (P np.sum passes), numpy B ms (Q): ratio R;
    calls per hop C and D

with the calls each makes per hop (``sys.setprofile``: the same count on any
machine). The two give the same faults (tests/feedback/test_health_core.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.stage_timing import calls_per_hop, replay, stage_arguments  # noqa: E402

SECONDS = 4
REPEATS = 5
BLOCKS = (25, 1000)


def recorded_calls(rows: int, cols: int, seconds: float, block: int):
    """(the counts, the monitor's (rows, cols, films, hop_s), every HealthMonitor.update call's arguments)."""
    from benchmarks.bench_scale import _pipeline_run
    from feedback.health import HealthMonitor

    calls = []
    original = HealthMonitor.update

    def record(self, *args):
        calls.append(tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in args))
        record.monitor = self
        return original(self, *args)

    HealthMonitor.update = record
    try:
        counts, (run,) = _pipeline_run(rows, cols, seconds, (block,))  # runs it once, as a warm-up
        calls.clear()
        run()
    finally:
        HealthMonitor.update = original
    m = record.monitor
    return counts, (*m.shape, m.films, m.hop_s), calls


def hop_calls(monitor, calls) -> float:
    monitor.reset()
    return calls_per_hop(monitor.update, calls, 0)


def main(argv: list[str] | None = None) -> int:
    args = stage_arguments("bench_health", __doc__, SECONDS, argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from feedback.health import HealthMonitor
    from tests.feedback.health_reference import ReferenceHealthMonitor

    clock = args.clock
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.lower().split("x"))
        for block in BLOCKS:
            counts, dims, calls = recorded_calls(rows, cols, args.seconds, block)
            compiled, numpy_ = HealthMonitor(*dims), ReferenceHealthMonitor(*dims)
            # the reference predates the drift compensation's unfollowed films (the pipeline's 8th argument)
            runs = ((compiled, "compiled", calls), (numpy_, "numpy", [a[:7] for a in calls]))
            best = {"compiled": np.inf, "numpy": np.inf, "sum": np.inf}
            for _ in range(REPEATS):
                for monitor, key, its_calls in runs:
                    monitor.reset()
                    best[key] = min(best[key], replay(monitor.update, its_calls, clock))
                s = clock()
                np.sum(counts)
                best["sum"] = min(best["sum"], clock() - s)
            ms = {k: v / args.seconds * 1e3 for k, v in best.items()}
            print(f"health {rows}x{cols} in {block}-frame blocks: compiled {ms['compiled']:.2f} ms per s of data "
                  f"({best['compiled'] / best['sum']:.1f} np.sum passes), numpy {ms['numpy']:.2f} ms "
                  f"({best['numpy'] / best['sum']:.1f}): ratio {best['numpy'] / best['compiled']:.1f}; calls per hop "
                  f"{hop_calls(compiled, calls):.0f} and {hop_calls(numpy_, runs[1][2]):.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
