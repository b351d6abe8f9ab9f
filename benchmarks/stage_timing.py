"""What the stage benchmarks (bench_health, bench_contrast_core) share: their command line, the
replay of recorded calls on one clock, and Python calls per hop counted with ``sys.setprofile``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence

CLOCKS = {"wall": time.perf_counter, "cpu": time.thread_time}


def stage_arguments(prog: str, doc: str, seconds: float, argv: list[str] | None) -> argparse.Namespace:
    """``--shapes``, ``--seconds`` and ``--clock`` (``args.clock`` is the clock function)."""
    ap = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    ap.add_argument("--shapes", default="16x8,64x64", help="comma-separated RxC shapes (default 16x8,64x64)")
    ap.add_argument("--seconds", type=float, default=seconds, help=f"seconds of data (default {seconds})")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                    help="the wall clock (default) or this thread's CPU time, for every timing alike")
    args = ap.parse_args([] if argv is None else argv)
    args.clock = CLOCKS[args.clock]
    return args


def replay(call: Callable, calls: Sequence[tuple], clock: Callable[[], float]) -> float:
    """Seconds on ``clock`` for ``call(*args)`` of every recorded ``args``."""
    s = clock()
    for args in calls:
        call(*args)
    return clock() - s


def calls_per_hop(call: Callable, calls: Sequence[tuple], hops_arg: int) -> float:
    """Python and C calls made per hop by ``call`` over the recorded calls; argument ``hops_arg`` of
    each call has one row per hop."""
    count = [0]

    def profile(frame, event, arg):
        if event == "call" or event == "c_call":
            count[0] += 1

    sys.setprofile(profile)
    try:
        for args in calls:
            call(*args)
    finally:
        sys.setprofile(None)
    return count[0] / sum(a[hops_arg].shape[0] for a in calls)
