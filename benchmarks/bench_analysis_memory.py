"""Peak memory of an analysis and of a study worker, for logs of minutes to ten hours.

    python -m benchmarks.bench_analysis_memory [--hours 1 10] [--keep DIR] [--what analyze study]

Each log is written by a synthetic writer: one minute of the tissue simulator (16x8 at 1 kHz,
grasp cycles over the liver's tumour, jaw gaps included) written again and again with running
sequence numbers and device times, so an hour is 3.6 M frames as a real recording would be.
Each log is then analysed in a fresh process, twice: ``analyze_recording`` (``palpate analyze``)
and ``study_log`` (one study task, what a Dask worker runs), with tracemalloc's peak of the
allocations made during the run and the process's peak RSS. The baseline, run in the same
invocation, is a one-minute log: a bounded analysis has the same peak whatever the log's length,
so the ratios should stay near 1 (on main, every map was kept: about 220 MB per hour).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MINUTE = 60_000  # frames of the repeated minute


def write_log(path: Path, minutes: int) -> float:
    """A log of ``minutes`` repeated simulated minutes; returns seconds taken."""
    import numpy as np

    from devices.log import LogWriter
    from devices.types import FrameBlock
    from sim import defaults
    from sim.forward import TissueSimulator
    from sim.phantoms import load_phantom
    from sim.pipeline_files import PipelineFiles

    t0 = time.perf_counter()
    info, films = defaults.device()
    sim = TissueSimulator(load_phantom("liver-with-tumour"), info, films=films, seed=0, position_mm=(20.0, 12.0))
    counts, gaps = [], []
    for _ in range(MINUTE // 1000):
        counts.append(sim.generate(1000))
        gaps.append(sim.last_jaw_gaps_mm())
    counts = np.concatenate(counts)
    gaps = np.round(np.concatenate(gaps) * 1000) / 1000  # as a jaw encoder reports it: 1 um
    files = PipelineFiles.load()
    with LogWriter(path, info, source="bench synthetic", attachments=files.attachments(), fsync=False) as w:
        for m in range(minutes):
            for a in range(0, MINUTE, 1000):
                k = m * MINUTE + a + np.arange(1000, dtype=np.int64)
                w.write_block(FrameBlock(info, counts[a:a + 1000], (k % 2**32).astype(np.uint32),
                                         (k * 1000).astype(np.uint64), k / 1000.0, gaps[a:a + 1000]))
    return time.perf_counter() - t0


def measure(path: Path, what: str, trace: bool = True) -> dict:
    """Run one analysis of ``path`` in a fresh process; its peaks (without ``trace``, the peak RSS only, at
    the analysis's own speed: tracemalloc slows Python's allocations several times)."""
    code = f"""
import json, resource, sys, time, tracemalloc
sys.path.insert(0, {str(ROOT)!r})
from devices.log import open_recording
from sim.analysis import analyze_recording
from app.study.session import study_log
if {trace!r}:
    tracemalloc.start()
t0 = time.perf_counter()
if {what!r} == "analyze":
    with open_recording({str(path)!r}) as rec:
        out = analyze_recording(rec)
    maps = out["maps"]
else:
    out = study_log({str(path)!r})
    assert out["ok"], out
    maps = out["maps"]
current, peak = tracemalloc.get_traced_memory() if {trace!r} else (float("nan"), float("nan"))
print(json.dumps({{"maps": maps, "peak_mb": peak / 2**20, "seconds": time.perf_counter() - t0,
                  "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_analysis_memory", description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 10.0], help="log lengths (default 1 10)")
    ap.add_argument("--keep", type=Path, default=None, help="write the logs here and keep them")
    ap.add_argument("--what", choices=("analyze", "study"), nargs="+", default=["analyze", "study"],
                    help="which to measure (default both; two invocations may share --keep's logs)")
    ap.add_argument("--rss-only", action="store_true",
                    help="no tracemalloc: the peak RSS only, at full speed (for logs of many hours)")
    args = ap.parse_args([] if argv is None else argv)
    with tempfile.TemporaryDirectory(prefix="palpate-analysis-mem-") as tmp:
        where = args.keep or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        runs = [("1 min (baseline)", 1)] + [(f"{h:g} h", int(round(h * 60))) for h in args.hours]
        base: dict = {}
        for label, minutes in runs:
            log = where / f"synthetic-{minutes}min.mcap"
            if not log.exists():
                took = write_log(log, minutes)
                print(f"wrote {label} log ({minutes * MINUTE} frames, {log.stat().st_size / 2**20:.0f} MB) "
                      f"in {took:.0f} s", flush=True)
            for what in args.what:
                r = measure(log, what, trace=not args.rss_only)
                if minutes == 1:
                    base[what] = r
                b = base[what]
                print(f"{what:7s} {label:16s} {r['maps']:8d} maps: tracemalloc peak {r['peak_mb']:7.1f} MB "
                      f"(ratio {r['peak_mb'] / b['peak_mb']:5.2f} vs 1 min), max RSS {r['max_rss_mb']:6.0f} MB "
                      f"(ratio {r['max_rss_mb'] / b['max_rss_mb']:4.2f}), {r['seconds']:.0f} s "
                      f"({minutes * 60 / max(r['seconds'], 1e-9):.0f}x real time)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
