"""Pipeline speed against array size: 16x8, 32x32 and 64x64 at 1 kHz, offline, 1000-frame blocks and live-size blocks.

    python -m benchmarks.run scale   (or python -m benchmarks.bench_scale [--shapes 16x8,64x64] [--live-block 0])

For each shape, SECONDS of a grasp (10 Hz vibration over a soft background with
a stiff inclusion, 2 counts of noise) through the feedback pipeline in
1000-frame blocks, against one ``np.sum`` pass over the same int16 counts, timed
side by side (interleaved, best of REPEATS, the machine is shared). Prints one
line per shape:

    scale RxC @ 1 kHz: N x real time (ratio R vs np.sum over the same counts)

and a second one for the blocks the live window feeds it (about one hop, 25
frames, per GUI tick), over LIVE_SECONDS of the same data, against 1000-frame
blocks of those seconds timed alongside (interleaved, best of REPEATS):

    scale RxC @ 1 kHz in 25-frame blocks (as the window feeds it): N x real time (ratio R vs 1000-frame blocks)

Each call of ``Pipeline.process`` that completes a hop makes a whole map, so at
25 frames a call the per-call cost (numpy calls on small arrays, Python per
stage) dominates where 1000-frame blocks spread it over 40 hops.

Then, per shape, where a run's time goes, from one more run with each stage
timed (the fastest of STAGE_REPEATS, in 1000-frame blocks), in ms per second of
data and in np.sum passes (the goal's unit):

    stages RxC, ms per s of data (np.sum passes): hop sums ..., window ..., ...

Each stage's own time: the reconstruction (and contact, tare) is the signal
stage's hop loop less the window and the regression inside it, "contrast" the
pressure contrast's reference fit (``feedback.pressure_contrast``), "maps" the
map stage less the readings, the alerts and the contrast (classes, tone, cues, one
``TactileMap`` per hop). A stage above the whole budget on its own says what
no saving elsewhere can reach.

Goals (issue 26, part 3): in 1000-frame blocks 16x8 at most 15 np.sum passes and 64x64 at most 8
(``PASSES_GOAL``); in 25-frame blocks at most 3x the 1000-frame cost at 16x8 and 1.5x at 64x64
(``LIVE_RATIO_GOAL``). Each line prints its goal beside it.

Then, per shape, the function calls each stage makes per hop in both block sizes
(``sys.setprofile``'s calls, Python's and C's: the same count on any machine,
where the times above swing with the load):

    calls RxC per hop in 25-frame blocks (1000-frame blocks), sys.setprofile: hop sums ..., health ..., ...

``--clock cpu`` times everything (the pipeline and ``np.sum`` alike) in this
thread's CPU time, which a shared machine's waiting for a core does not inflate;
``--compile`` first prints what the compiled cores (feedback/health_core.py and
feedback/pressure_contrast_core.py, numba) cost a fresh process: each one's first
run with an empty cache, and an import from the cache.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SECONDS = 10
BLOCK = 1000
LIVE_BLOCK = 25  # frames per call as the window feeds the pipeline (one hop per GUI tick)
LIVE_SECONDS = 4
REPEATS = 5
STAGE_REPEATS = 3
SHAPES = ((16, 8), (32, 32), (64, 64))
_CLOCK = {"wall": time.perf_counter, "cpu": time.thread_time}  # --clock: what every ratio is timed with
_clock = time.perf_counter
PASSES_GOAL = {(16, 8): 15, (64, 64): 8}  # issue 26: np.sum passes per second of data, 1000-frame blocks
LIVE_RATIO_GOAL = {(16, 8): 3.0, (64, 64): 1.5}  # ... and 25-frame blocks over 1000-frame blocks


def grasp_counts(dev, curve, seconds: float, seed: int = 0) -> np.ndarray:
    """Counts of a held grasp vibrating at 10 Hz: 20 kPa around a 200 kPa inclusion, 2 counts noise."""
    from feedback.conditioning import FilmForward

    n = int(seconds * dev.sample_rate_hz)
    t = np.arange(n) / dev.sample_rate_hz
    modulus = np.full((dev.rows, dev.cols), 20.0)
    r0, c0 = dev.rows // 3, dev.cols // 3
    modulus[r0:r0 + max(1, dev.rows // 4), c0:c0 + max(1, dev.cols // 3)] = 200.0
    ratio = curve.force_ratio(modulus)
    total = (0.2 * np.clip(t / 0.3, 0, 1) + 0.05 * np.sin(2 * np.pi * 10 * t))[:, None, None]
    out = np.empty((n, dev.rows, dev.cols, 2), np.int16)
    ff = FilmForward(dev)
    rng = np.random.default_rng(seed)
    for a in range(0, n, BLOCK):  # in blocks: a 64x64 float64 force array of 10 s is 650 MB
        tt = np.broadcast_to(total[a:a + BLOCK], (min(BLOCK, n - a), dev.rows, dev.cols))
        forces = np.stack([ratio * tt, tt], -1)
        out[a:a + BLOCK] = ff.counts(forces, rng.normal(0, 2.0, forces.shape))
    return out


def _pipeline_run(rows: int, cols: int, seconds: float, blocks_of: tuple[int, ...]):
    """Counts of ``seconds`` of a grasp and one timed run of the pipeline per block size in ``blocks_of``."""
    from benchmarks.shapes import device_of_shape
    from devices.types import FrameBlock
    from feedback.calibration import load_calibration
    from feedback.pipeline import Pipeline

    dev = device_of_shape(rows, cols)
    curve = load_calibration()
    counts = grasp_counts(dev, curve, seconds)
    n = counts.shape[0]
    t_us = (np.arange(n) * 1000).astype(np.uint64)
    block = FrameBlock(dev.info, counts, np.arange(n, dtype=np.uint32), t_us, t_us * 1e-6)
    pipe = Pipeline(dev, curve)

    def runner(size: int):
        blocks = [block.slice(a, a + size) for a in range(0, n, size)]

        def run() -> float:
            s = _clock()
            pipe.reset()
            maps = 0
            for b in blocks:
                maps += len(pipe.process(b))
            took = _clock() - s
            assert maps == n // pipe.hop_frames, (maps, n, pipe.hop_frames)  # the pipeline made its maps
            return took

        run()  # warm-up
        return run

    return counts, [runner(size) for size in blocks_of]


def measure(rows: int, cols: int, seconds: float = SECONDS, block: int | None = None) -> tuple[float, float]:
    """(pipeline seconds, np.sum seconds) for ``seconds`` of data in ``block``-frame blocks (default
    BLOCK), best of REPEATS, interleaved."""
    counts, (run,) = _pipeline_run(rows, cols, seconds, (BLOCK if block is None else block,))
    best_pipe = best_sum = np.inf
    for _ in range(REPEATS):
        best_pipe = min(best_pipe, run())
        s = _clock()
        np.sum(counts)
        best_sum = min(best_sum, _clock() - s)
    return best_pipe, best_sum


def measure_live(rows: int, cols: int, block: int = LIVE_BLOCK, seconds: float = LIVE_SECONDS
                 ) -> tuple[float, float]:
    """(pipeline seconds in ``block``-frame blocks, in BLOCK-frame blocks) for ``seconds`` of data,
    best of REPEATS, interleaved."""
    _, (small, large) = _pipeline_run(rows, cols, seconds, (block, BLOCK))
    best_small = best_large = np.inf
    for _ in range(REPEATS):
        best_small = min(best_small, small())
        best_large = min(best_large, large())
    return best_small, best_large


def _stage_methods() -> list[tuple[str, type, str]]:
    """(label, class, method) of each timed stage: the pipeline's calls, its signal stage's, the map stage's."""
    import feedback.force_window as force_window
    import feedback.pipeline as pipeline_module
    from feedback.adaptive_window import AdaptiveWindow
    from feedback.alerts import AlertMonitor, alert_kinds
    from feedback.force_window import ForceWindow
    from feedback.health import HealthMonitor
    from feedback.map_readings import ReadingStage
    from feedback.pipeline import Pipeline

    return [("process", Pipeline, "process"), ("hop sums", ForceWindow, "_sum_hops"),
            ("close", ForceWindow, "_close_hops"), ("window", AdaptiveWindow, "push"),
            ("regression", ForceWindow, "_regression"), ("map stage", Pipeline, "_maps"),
            ("readings", ReadingStage, "read"), ("alerts", AlertMonitor, "update"),
            ("health sums", force_window, "_film_health_sums"), ("health", HealthMonitor, "update"),
            ("contrast", pipeline_module, "pressure_contrast"),
            *((f"alerts.{k.name}", k, "update") for k in alert_kinds() if "update" in vars(k))]


@contextlib.contextmanager
def _timed_stages(totals: dict[str, float]):
    """Within the block, every call of a stage's method adds its wall time to ``totals[label]``."""
    patched = []

    def timed(label, fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            start = _clock()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[label] = totals.get(label, 0.0) + _clock() - start
        return wrapper

    try:
        for label, cls, name in _stage_methods():
            fn = vars(cls)[name]  # a class's method, or a module's function
            patched.append((cls, name, fn))
            setattr(cls, name, timed(label, fn))
        yield totals
    finally:
        for cls, name, fn in reversed(patched):
            setattr(cls, name, fn)


def measure_stages(rows: int, cols: int, seconds: float = SECONDS) -> tuple[dict[str, float], float]:
    """(own seconds of each stage in the fastest of STAGE_REPEATS timed runs, np.sum seconds over the counts)."""
    counts, (run,) = _pipeline_run(rows, cols, seconds, (BLOCK,))
    best: dict[str, float] | None = None
    best_sum = np.inf
    for _ in range(STAGE_REPEATS):
        with _timed_stages({}) as totals:
            run()
        if best is None or totals["process"] < best["process"]:
            best = dict(totals)
        s = _clock()
        np.sum(counts)
        best_sum = min(best_sum, _clock() - s)
    return _own(best), best_sum


def _own(t: dict[str, float]) -> dict[str, float]:
    """Each stage's own share of the stage totals ``t`` (seconds or calls): a stage less the stages inside it."""
    return {"hop sums": t["hop sums"] - t["health sums"], "health sums": t["health sums"],
           "health": t["health"], "window": t["window"], "regression": t["regression"],
           "reconstruction": t["close"] - t["window"] - t["regression"], "readings": t["readings"],
           "alerts": t["alerts"], **{k: v for k, v in t.items() if k.startswith("alerts.")},
           "contrast": t.get("contrast", 0.0),
           "maps": t["map stage"] - t["readings"] - t["alerts"] - t.get("contrast", 0.0) - t["health"],
           "the rest": t["process"] - t["hop sums"] - t["close"] - t["map stage"], "total": t["process"]}


@contextlib.contextmanager
def _counted_stages(totals: dict[str, float]):
    """Within the block, every call of a stage's method adds the function calls made inside it (Python's
    and C's, as ``sys.setprofile`` sees them: the same count on any machine) to ``totals[label]``."""
    count = [0]

    def profile(frame, event, arg):
        if event == "call" or event == "c_call":
            count[0] += 1

    def counted(label, fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            start = count[0]
            try:
                return fn(*args, **kwargs)
            finally:
                totals[label] = totals.get(label, 0) + count[0] - start
        return wrapper

    patched = []
    try:
        for label, cls, name in _stage_methods():
            fn = vars(cls)[name]
            patched.append((cls, name, fn))
            setattr(cls, name, counted(label, fn))
        sys.setprofile(profile)
        yield totals
    finally:
        sys.setprofile(None)
        for cls, name, fn in reversed(patched):
            setattr(cls, name, fn)


def measure_calls(rows: int, cols: int, seconds: float = LIVE_SECONDS, blocks_of: tuple[int, ...] = (LIVE_BLOCK, BLOCK)
                  ) -> list[dict[str, float]]:
    """Each stage's own function calls per hop, for ``seconds`` of data in each block size of ``blocks_of``."""
    counts, runs = _pipeline_run(rows, cols, seconds, blocks_of)
    from benchmarks.shapes import device_of_shape
    from feedback.pipeline import Pipeline

    hops = counts.shape[0] // Pipeline(device_of_shape(rows, cols)).hop_frames
    out = []
    for run in runs:
        with _counted_stages({}) as totals:
            run()
        out.append({k: v / hops for k, v in _own(totals).items()})
    return out


def calls_line(rows: int, cols: int, per_hop: list[dict[str, float]], blocks_of: tuple[int, ...]) -> str:
    small, large = per_hop
    kinds = ", ".join(f"{k.split('.', 1)[1].replace('_', ' ')} {small[k]:.0f} ({large[k]:.0f})" for k in small
                      if k.startswith("alerts."))
    parts = [f"{k} {small[k]:.0f} ({large[k]:.0f})" + (f" [{kinds}]" if k == "alerts" else "") for k in small
             if not k.startswith("alerts.") and k != "total"]
    return (f"calls {rows}x{cols} per hop in {blocks_of[0]}-frame blocks ({blocks_of[1]}-frame blocks), "
            f"sys.setprofile: " + ", ".join(parts) + f"; total {small['total']:.0f} ({large['total']:.0f})")


def compile_line() -> str:
    """The compiled health core's first run in a fresh process with an empty cache, and a cached import:
    wall time and the process's CPU time (which a shared machine's load inflates less)."""
    import os
    import resource
    import subprocess
    import tempfile

    def took(code: str, env: dict) -> tuple[float, float]:
        cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
        s = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=Path(__file__).resolve().parents[1])
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.perf_counter() - s, after.ru_utime + after.ru_stime - cpu.ru_utime - cpu.ru_stime

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        bare = took("import numba, numpy", env)
        first = took("import feedback.health_core", env)
        cached = min(took("import feedback.health_core", env) for _ in range(3))
        contrast = took("import feedback.pressure_contrast_core", env)  # the health core cached by now
        both = min(took("import feedback.health_core, feedback.pressure_contrast_core", env) for _ in range(3))
    return (f"health core (numba): first run {first[0]:.2f} s ({first[1]:.2f} s CPU) with an empty cache "
            f"(compiling), then {cached[0]:.2f} s ({cached[1]:.2f} s CPU) an import from the cache; a process "
            f"that imports numba and numpy alone {bare[0]:.2f} s ({bare[1]:.2f} s CPU)\n"
            f"pressure contrast core (numba): first run {contrast[0]:.2f} s ({contrast[1]:.2f} s CPU) compiling, "
            f"then both cores from the cache {both[0]:.2f} s ({both[1]:.2f} s CPU)")


def stage_line(rows: int, cols: int, own: dict[str, float], t_sum: float, seconds: float) -> str:
    def ms(v: float) -> str:
        return f"{v / seconds * 1e3:.2f} ({v / t_sum:.1f})"

    kinds = ", ".join(f"{k.split('.', 1)[1].replace('_', ' ')} {ms(v)}" for k, v in own.items()
                      if k.startswith("alerts.") and v > 0)
    parts = [f"{k} {ms(v)}" + (f" [{kinds}]" if k == "alerts" else "") for k, v in own.items()
             if not k.startswith("alerts.") and k != "total"]
    return (f"stages {rows}x{cols}, ms per s of data (np.sum passes): " + ", ".join(parts)
            + f"; total {ms(own['total'])} (a timed run{_budget(rows, cols, t_sum, seconds)})")


def _budget(rows: int, cols: int, t_sum: float, seconds: float) -> str:
    """Issue 26's budget of the shape in np.sum passes (16x8 and 64x64 only), as text."""
    passes = PASSES_GOAL.get((rows, cols))
    if passes is None:
        return ""
    return f"; the goal's budget: {passes} np.sum passes, {passes * t_sum / seconds * 1e3:.2f} ms"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_scale", description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default=",".join(f"{r}x{c}" for r, c in SHAPES),
                    help="comma-separated RxC shapes (default 16x8,32x32,64x64)")
    ap.add_argument("--seconds", type=float, default=SECONDS, help=f"seconds of data per shape (default {SECONDS})")
    ap.add_argument("--live-block", type=int, default=LIVE_BLOCK,
                    help=f"frames per call for the live-size line (default {LIVE_BLOCK}; 0: no such line)")
    ap.add_argument("--live-seconds", type=float, default=LIVE_SECONDS,
                    help=f"seconds of data for the live-size line (default {LIVE_SECONDS})")
    ap.add_argument("--no-stages", dest="stages", action="store_false",
                    help="leave out the per-stage line of each shape (one more run per shape)")
    ap.add_argument("--no-calls", dest="calls", action="store_false",
                    help="leave out the per-stage function calls per hop of each shape (sys.setprofile)")
    ap.add_argument("--clock", choices=sorted(_CLOCK), default="wall",
                    help="time with the wall clock (default) or this thread's CPU time (steadier on a shared "
                         "machine: waiting for a core is not counted; the pipeline and np.sum alike)")
    ap.add_argument("--compile", action="store_true",
                    help="first the compiled cores' (health, pressure contrast) first-run (compile) and cached "
                         "import times")
    args = ap.parse_args([] if argv is None else argv)
    global _clock
    _clock = _CLOCK[args.clock]
    if args.compile:
        print(compile_line(), flush=True)
    for shape in args.shapes.split(","):
        rows, cols = (int(v) for v in shape.lower().split("x"))
        t_pipe, t_sum = measure(rows, cols, args.seconds)
        print(f"scale {rows}x{cols} @ 1 kHz: {args.seconds / t_pipe:.0f} x real time "
              f"(ratio {t_pipe / t_sum:.1f} vs np.sum over the same counts, {t_sum * 1e3:.2f} ms for "
              f"{args.seconds:g} s; pipeline {t_pipe / args.seconds * 1e3:.2f} ms per s of data"
              + (f"; goal at most {PASSES_GOAL[rows, cols]}" if (rows, cols) in PASSES_GOAL else "")
              + ")", flush=True)
        if args.stages:
            own, t_sum_stages = measure_stages(rows, cols, args.seconds)
            print(stage_line(rows, cols, own, t_sum_stages, args.seconds), flush=True)
        if args.live_block > 0:
            t_small, t_large = measure_live(rows, cols, args.live_block, args.live_seconds)
            s = args.live_seconds
            print(f"scale {rows}x{cols} @ 1 kHz in {args.live_block}-frame blocks (as the window feeds it): "
                  f"{s / t_small:.0f} x real time (ratio {t_small / t_large:.2f} vs {BLOCK}-frame blocks; "
                  f"pipeline {t_small / s * 1e3:.2f} ms per s of data, {t_small / s * args.live_block * 1e3:.0f} us "
                  f"per call; {t_large / s * 1e3:.2f} ms in {BLOCK}-frame blocks"
                  + (f"; goal at most {LIVE_RATIO_GOAL[rows, cols]:g}" if (rows, cols) in LIVE_RATIO_GOAL else "")
                  + ")", flush=True)
        if args.calls and args.live_block > 0:
            blocks_of = (args.live_block, BLOCK)
            print(calls_line(rows, cols, measure_calls(rows, cols, args.live_seconds, blocks_of), blocks_of), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
