"""The pressure contrast alone: the compiled stage against the numpy statement it replaced, in the same run.

    python -m benchmarks.bench_contrast_core [--shapes 16x8,64x64] [--clock cpu]

The pipeline runs bench_scale's grasp (SECONDS of it) once per block size, and
every call it makes of ``pressure_contrast`` is kept with its arguments. Those
calls are then replayed, interleaved and best of REPEATS, through
``feedback.pressure_contrast.pressure_contrast`` (the compiled core,
feedback/pressure_contrast_core.py) and through
``tests.feedback.pressure_contrast_reference.reference_contrast`` (the same
stage as numpy array operations over a block's hops, the implementation
before), both on one BLAS thread as the pipeline runs them
(``feedback.blas_threads``), against one ``np.sum`` pass over the same counts.
One line per shape and block size:

    contrast RxC in N-frame blocks: compiled A ms per s of data (P np.sum passes), numpy B ms (Q): ratio R;
    calls per hop C and D

with the calls each makes per hop (``sys.setprofile``: the same count on any
machine). The two agree (tests/feedback/test_pressure_contrast_core.py).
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
    """(the counts, every ``pressure_contrast`` call's arguments) of the pipeline on bench_scale's grasp."""
    import feedback.pipeline as pipeline_module
    from benchmarks.bench_scale import _pipeline_run

    calls = []
    original = pipeline_module.pressure_contrast

    def record(*args):
        calls.append(tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in args))
        return original(*args)

    pipeline_module.pressure_contrast = record
    try:
        counts, (run,) = _pipeline_run(rows, cols, seconds, (block,))  # runs it once, as a warm-up
        calls.clear()
        run()
    finally:
        pipeline_module.pressure_contrast = original
    return counts, calls


def main(argv: list[str] | None = None) -> int:
    args = stage_arguments("bench_contrast_core", __doc__, SECONDS, argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from feedback.blas_threads import OneBlasThread
    from feedback.pressure_contrast import pressure_contrast
    from tests.feedback.pressure_contrast_reference import reference_contrast

    clock = args.clock
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.lower().split("x"))
        for block in BLOCKS:
            counts, calls = recorded_calls(rows, cols, args.seconds, block)
            best = {"compiled": np.inf, "numpy": np.inf, "sum": np.inf}
            for _ in range(REPEATS):
                with OneBlasThread():
                    best["compiled"] = min(best["compiled"], replay(pressure_contrast, calls, clock))
                    best["numpy"] = min(best["numpy"], replay(reference_contrast, calls, clock))
                s = clock()
                np.sum(counts)
                best["sum"] = min(best["sum"], clock() - s)
            ms = {k: v / args.seconds * 1e3 for k, v in best.items()}
            print(f"contrast {rows}x{cols} in {block}-frame blocks: compiled {ms['compiled']:.2f} ms per s of data "
                  f"({best['compiled'] / best['sum']:.1f} np.sum passes), numpy {ms['numpy']:.2f} ms "
                  f"({best['numpy'] / best['sum']:.1f}): ratio {best['numpy'] / best['compiled']:.1f}; calls per hop "
                  f"{calls_per_hop(pressure_contrast, calls, 1):.0f} and {calls_per_hop(reference_contrast, calls, 1):.0f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
