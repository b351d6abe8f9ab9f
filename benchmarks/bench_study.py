"""Study speed-up on Dask: simulated logs studied with 1 worker (no Dask) and 2 local workers.

    python -m benchmarks.bench_study [--logs N] [--seconds S]  (or python -m benchmarks.run study)

Writes N simulated logs of S seconds each (``palpate simulate``, liver with a
tumour at different positions and forces), then times ``run_study`` over them
with ``workers=1`` (in this process, the baseline), ``workers=2`` (a
LocalCluster of 2 worker processes on 127.0.0.1, its start-up and shut-down
included, as a user pays them), two plain processes with half the logs each
(no Dask: what this machine's two cores give this work, the ceiling), and on an existing cluster (``dask scheduler``
and ``--cluster-workers`` ``dask worker`` processes on 127.0.0.1, started
before the timed runs, as a lab's cluster is), twice each. Prints the best times, the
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

ROOT = Path(__file__).resolve().parents[1]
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


class ExistingCluster:
    """A Dask scheduler and ``workers`` worker processes (one thread each) on 127.0.0.1, started as an operator
    would (``dask scheduler``, ``dask worker``: docs/study.md), before the study and apart from its time."""

    def __init__(self, folder: Path, workers: int) -> None:
        self.folder, self.workers, self.procs = folder, workers, []

    def __enter__(self) -> str:
        import json
        import subprocess

        dask = str(Path(sys.executable).with_name("dask"))
        spec = self.folder / "scheduler.json"
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        self.procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                            "--no-dashboard", "--scheduler-file", str(spec)], **quiet))
        deadline = time.monotonic() + 60
        while not spec.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(spec.read_text())["address"]
        for _ in range(self.workers):
            self.procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard",
                                                "--host", "127.0.0.1"], cwd=ROOT, **quiet))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(self.workers, timeout=120)
        return address

    def __exit__(self, *exc) -> None:
        for proc in reversed(self.procs):
            proc.terminate()
        for proc in self.procs:
            proc.wait(30)


def _best_on(paths: list[str], scheduler: str) -> tuple[float, list[dict]]:
    from app.study.run import run_study

    best, result = float("inf"), []
    for _ in range(REPEATS):
        start = time.perf_counter()
        result = run_study(paths, scheduler=scheduler)
        best = min(best, time.perf_counter() - start)
    return best, result


_HALF = """
import sys, time
from app.study.run import run_study
start = float(sys.argv[1])
time.sleep(max(start - time.monotonic(), 0.0))
run_study(sys.argv[2:])
print(time.monotonic())
"""


def _best_plain(paths: list[str], processes: int) -> float:
    """The machine's own ceiling: the logs split over ``processes`` plain Python processes (no Dask),
    started together once imported, timed from the common start to the last one's end."""
    import subprocess

    best = float("inf")
    for _ in range(REPEATS):
        start = time.monotonic() + 8.0  # after every process has imported the pipeline
        procs = [subprocess.Popen([sys.executable, "-c", _HALF, repr(start), *paths[k::processes]],
                                  cwd=ROOT, stdout=subprocess.PIPE, text=True) for k in range(processes)]
        ends = [float(proc.communicate()[0].split()[-1]) for proc in procs]
        best = min(best, max(ends) - start)
    return best


def _same(a: list[dict], b: list[dict]) -> bool:
    """The two runs' per-log results equal to the last digit (arrays element by element)."""
    import numpy as np

    def equal(x, y) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(equal(x[k], y[k]) for k in x)
        if isinstance(x, list | tuple) and isinstance(y, list | tuple):
            return len(x) == len(y) and all(equal(u, v) for u, v in zip(x, y, strict=True))
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return np.array_equal(x, y, equal_nan=True)
        return x == y or (x != x and y != y)  # NaN in both
    return equal(a, b)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_study")
    parser.add_argument("--logs", type=int, default=LOGS)
    parser.add_argument("--seconds", type=float, default=SECONDS)
    parser.add_argument("--cluster-workers", type=int, default=2,
                        help="worker processes of the existing cluster (default 2; 0: no such run)")
    args = parser.parse_args(argv or [])
    with tempfile.TemporaryDirectory(prefix="palpate-bench-study-") as tmp:
        print(f"writing {args.logs} simulated logs of {args.seconds:g} s ...", flush=True)
        paths = _write_logs(Path(tmp), args.logs, args.seconds)
        load_before = os.getloadavg()
        serial_s, serial = _best(paths, 1)
        dask_s, parallel = _best(paths, 2)
        plain_s = _best_plain(paths, 2)
        cluster_s, on_cluster = float("nan"), parallel
        if args.cluster_workers:
            with ExistingCluster(Path(tmp), args.cluster_workers) as address:
                cluster_s, on_cluster = _best_on(paths, address)
    data_s = args.logs * args.seconds
    print(f"load average before the runs: {' '.join(f'{x:.2f}' for x in load_before)}")
    print(f"workers=1 (no Dask): {serial_s:6.2f} s for {data_s:g} s of logs "
          f"({data_s / serial_s:5.1f}x real time)")
    print(f"workers=2 (LocalCluster, start-up included): {dask_s:6.2f} s "
          f"({data_s / dask_s:5.1f}x real time)")
    print(f"speed-up with 2 workers: ratio {serial_s / dask_s:.2f} vs workers=1 (goal >= 1.8 on a quiet machine)")
    print(f"the machine's ceiling, 2 plain processes with half the logs each (no Dask, imports excluded): "
          f"{plain_s:6.2f} s, ratio {serial_s / plain_s:.2f} vs workers=1")
    if args.cluster_workers:
        print(f"an existing cluster (dask scheduler + {args.cluster_workers} dask worker processes, started "
              f"before): {cluster_s:6.2f} s ({data_s / cluster_s:5.1f}x real time), ratio {serial_s / cluster_s:.2f} "
              f"vs workers=1; results identical: {_same(serial, on_cluster)}")
    print(f"load average after the runs: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    same = _same(serial, parallel) and _same(serial, on_cluster)
    print(f"results identical to workers=1: {same}")
    if not same:
        raise SystemExit("the two runs differ")


if __name__ == "__main__":
    main(sys.argv[1:])
