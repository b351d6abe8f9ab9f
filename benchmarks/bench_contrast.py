"""The pressure contrast's two references side by side: the rim fitted each hop against the uniform pattern.

    python -m benchmarks.run contrast   (or python -m benchmarks.bench_contrast [--shapes 16x8,64x64])

For each shape, one second of hops (40) of a grasp on a synthetic face (a rim that carries more by
how much the thickness and modulus say, 1 % of noise), through ``feedback.pressure_contrast`` on the
rim fitted each hop (the baseline) and on a uniform pattern of 15 synthetic sheets looked up at the
hop's thickness and modulus, interleaved, best of REPEATS (the machine is shared). Prints per shape:

    contrast RxC: fitted rim N ms, pattern M ms per second of data (ratio M/N)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from feedback.pressure_contrast import ContrastReference, pressure_contrast
from feedback.uniform_pattern import UniformPattern

REPEATS = 5
HOPS = 40  # one second at the default 25 ms hop


def _sheet(rows: int, cols: int, thickness_mm: float, modulus_kpa: float) -> np.ndarray:
    i, j = np.indices((rows, cols))
    from_end, from_side = np.minimum(i, rows - 1 - i), np.minimum(j, cols - 1 - j)
    end = 0.2 * np.log(thickness_mm) - 0.05 * np.log(modulus_kpa) + 0.3
    side = 0.3 * np.log(thickness_mm) - 0.04 * np.log(modulus_kpa) + 0.3
    return 0.05 * np.exp(end * np.exp(-from_end / 1.5) + side * np.exp(-from_side / 1.2))


def bench(rows: int, cols: int) -> tuple[float, float]:
    """Best seconds per second of data: (fitted rim, pattern)."""
    grid = [(t, e) for t in (1.5, 3.0, 6.0, 12.0, 20.0) for e in (3.0, 30.0, 300.0)]
    pattern = UniformPattern.from_forces([_sheet(rows, cols, t, e) for t, e in grid], [t for t, _ in grid],
                                         [e for _, e in grid], 1.0)
    rng = np.random.default_rng(0)
    force = _sheet(rows, cols, 5.0, 8.0)[None] * (1.0 + 0.01 * rng.standard_normal((HOPS, rows, cols)))
    contact = np.ones(force.shape, bool)
    modulus, thickness = np.full(force.shape, 8.0), np.full(HOPS, 5.0)
    refs = (ContrastReference(rows, cols), ContrastReference(rows, cols, pattern))
    best = [float("inf")] * 2
    for _ in range(REPEATS):
        for n, ref in enumerate(refs):
            t0 = time.perf_counter()
            pressure_contrast(ref, force, contact, 1e-5, modulus, thickness)
            best[n] = min(best[n], time.perf_counter() - t0)
    return best[0], best[1]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="16x8,64x64")
    args = ap.parse_args(argv)
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.lower().split("x"))
        rim, pat = bench(rows, cols)
        print(f"contrast {rows}x{cols}: fitted rim {1e3 * rim:.2f} ms, pattern {1e3 * pat:.2f} ms per second of data "
              f"(ratio {pat / rim:.2f})", flush=True)


if __name__ == "__main__":
    main()
