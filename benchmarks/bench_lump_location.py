"""The buried lump's location: the fitted peak against the weighted centroid it replaced.

    python -m benchmarks.run lump_location   (or python -m benchmarks.bench_lump_location)

For each shape, a synthetic map (a rim that carries 1.5x, a lump's peak centred 0.2 taxels beyond the last
row, 0.2 % noise) through ``feedback.alerts.lump_location.locate_lump`` and ``centroid`` (the baseline),
interleaved, best of REPEATS (the machine is shared). The alert locates its lump when it raises and when it
restates its message (at most every ``RESTATE_S``, 0.25 s), never per hop. Prints per shape:

    location RxC: centroid N ms, fit M ms a call (ratio M/N); at the restate rate F ms per second of data
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from feedback.alerts.base import RESTATE_S
from feedback.alerts.lump_location import centroid, locate_lump

REPEATS = 7
CALLS = 5


def _map(rows: int, cols: int):
    i, j = np.indices((rows, cols))
    ref = 0.05 * (1.0 + 0.5 * ((i == 0) | (i == rows - 1) | (j == 0) | (j == cols - 1)))
    peak = 0.02 * (1.0 + ((i - rows + 0.8) ** 2 + (j - cols / 2.3) ** 2) / 9.0) ** -1.5
    force = ref + peak + np.random.default_rng(0).normal(0.0, 1e-4, ref.shape)
    contrast = force / ref
    se = np.full(ref.shape, 0.01)
    return np.log(contrast) >= 5 * se, force, contrast, se


def bench(rows: int, cols: int) -> tuple[float, float]:
    """Best seconds a call: (centroid, fit)."""
    region, force, contrast, se = _map(rows, cols)
    best = [np.inf, np.inf]
    for _ in range(REPEATS):
        for n, run in enumerate((lambda: centroid(region, contrast),
                                 lambda: locate_lump(region, force, contrast, se, 1.0))):
            t0 = time.perf_counter()
            for _ in range(CALLS):
                run()
            best[n] = min(best[n], (time.perf_counter() - t0) / CALLS)
    return best[0], best[1]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="16x8,64x64")
    args = ap.parse_args(argv)
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.split("x"))
        base, fit = bench(rows, cols)
        print(f"location {rows}x{cols}: centroid {1e3 * base:.3f} ms, fit {1e3 * fit:.2f} ms a call "
              f"(ratio {fit / base:.0f}); at the restate rate {1e3 * fit / RESTATE_S:.1f} ms per second of data",
              flush=True)


if __name__ == "__main__":
    main()
