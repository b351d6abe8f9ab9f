"""Study speed-up on Dask: simulated logs studied with 1 worker (no Dask) and 2 local workers.

    python -m benchmarks.bench_study [--logs N] [--seconds S]  (or python -m benchmarks.run study)

Writes N simulated logs of S seconds each (``palpate simulate``, liver with a
tumour at different positions and forces), then times ``run_study`` over them
with ``workers=1`` (in this process, the baseline) and ``workers=2`` (a
LocalCluster of 2 worker processes on 127.0.0.1, its start-up and shut-down
included, as a user pays them), twice each. Prints the best times, the
speed-up as a ratio against workers=1, and checks that both gave the same
results. The machine has 2 cores shared with other work: see the load average
printed with it.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LOGS = 12
SECONDS = 10.0
REPEATS = 2


def _write_logs(folder: Path, n: int, seconds: float) -> list[str]:
    from app.cli import main

    os.environ.setdefault("PALPATE_LIBRARY", str(folder / "library.sqlite"))  # not the user's own
    paths = []
    for k in range(n):
        out = folder / f"sim-{k:03d}.mcap"
        code = main(["simulate", "--tissue", "liver-with-tumour", "--position-mm",
                     str(12 + 16 * k / max(n - 1, 1)), "12", "--duration", str(seconds),
                     "--force-n", str(5 + k % 8), "--seed", str(k), "--out", str(out)])
        if code != 0:
            raise SystemExit(f"simulate failed for {out}")
        paths.append(str(out))
    return paths


def _best(paths: list[str], workers: int) -> tuple[float, list[dict]]:
    from app.study.run import run_study

    best, result = float("inf"), []
    for _ in range(REPEATS):
        start = time.perf_counter()
        result = run_study(paths, workers=workers)
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_study")
    parser.add_argument("--logs", type=int, default=LOGS)
    parser.add_argument("--seconds", type=float, default=SECONDS)
    args = parser.parse_args(argv or [])
    with tempfile.TemporaryDirectory(prefix="palpate-bench-study-") as tmp:
        print(f"writing {args.logs} simulated logs of {args.seconds:g} s ...", flush=True)
        paths = _write_logs(Path(tmp), args.logs, args.seconds)
        serial_s, serial = _best(paths, 1)
        dask_s, parallel = _best(paths, 2)
    data_s = args.logs * args.seconds
    print(f"load average before the runs: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"workers=1 (no Dask): {serial_s:6.2f} s for {data_s:g} s of logs "
          f"({data_s / serial_s:5.1f}x real time)")
    print(f"workers=2 (LocalCluster, start-up included): {dask_s:6.2f} s "
          f"({data_s / dask_s:5.1f}x real time)")
    print(f"speed-up with 2 workers: ratio {serial_s / dask_s:.2f} vs workers=1")
    same = serial == parallel
    print(f"results identical to workers=1: {same}")
    if not same:
        raise SystemExit("the two runs differ")


if __name__ == "__main__":
    main(sys.argv[1:])
