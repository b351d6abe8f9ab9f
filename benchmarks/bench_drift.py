"""What the drift compensation costs the live path: 25-frame blocks (one hop each), its three cases side by side.

    python -m benchmarks.bench_drift [--seconds S] [--rounds N]

The same 16x8 simulated grasps (liver at (45, 15) mm, one every 2.8 s) are read one
hop a block, as a live source hands them over, by three pipelines, interleaved round
by round: the compensation off (the baseline), on over clean frames (it only checks
when to learn), and on over frames with a drift it has learnt (its offset applied on
every hop). Prints each case's time per hop and its ratio to the baseline of the
same round; the lowest ratio over the rounds is the least disturbed by other work.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BLOCK = 25


def frames(seconds: float, faults: list[str]):
    from devices.sensor_faults import FaultedGenerator, SensorFault
    from sim.forward import TissueSimulator
    from sim.grasp import GraspProfile
    from sim.phantoms import load_phantom

    sim = TissueSimulator.for_device(load_phantom("liver-with-tumour"), None, profile=GraspProfile(), seed=0,
                                     position_mm=(45, 15))
    return FaultedGenerator(sim, [SensorFault.parse(f) for f in faults], seed=0).generate(int(seconds * 1000))


def per_hop_us(counts, compensate: bool) -> float:
    from feedback.health import HealthSettings
    from feedback.pipeline import Pipeline, PipelineSettings

    p = Pipeline(settings=PipelineSettings(health=HealthSettings(drift_compensation=compensate)))
    hops = 0
    t0 = time.perf_counter()
    for a in range(0, len(counts), BLOCK):
        hops += len(p.process(counts[a:a + BLOCK]))
    return (time.perf_counter() - t0) / hops * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    clean = frames(args.seconds, [])
    drifting = frames(args.seconds, ["drift=2:5,3,total", "drift=3:9,1,rigid"])
    print(f"drift compensation, live path ({BLOCK}-frame blocks), {args.seconds:g} s of 16x8 frames, "
          f"load {os.getloadavg()[0]:.1f}")
    best = {"on, clean": float("inf"), "on, drift applied": float("inf")}
    for r in range(args.rounds):
        base = per_hop_us(clean, False)
        on = per_hop_us(clean, True)
        applied = per_hop_us(drifting, True)
        print(f"round {r + 1}: off {base:.0f} us/hop; on, clean {on:.0f} ({on / base:.3f}x); "
              f"on, drift applied {applied:.0f} ({applied / base:.3f}x); load {os.getloadavg()[0]:.1f}")
        best["on, clean"] = min(best["on, clean"], on / base)
        best["on, drift applied"] = min(best["on, drift applied"], applied / base)
    print("lowest ratios: " + ", ".join(f"{k} {v:.3f}x" for k, v in best.items()))
    print(learn_cost())


def learn_cost(calls: int = 2000) -> str:
    """The compensation's own step per hop, timed alone: an open-jaw hop that learns nothing, one that learns."""
    import numpy as np

    from feedback.device_config import load_device_config
    from feedback.health import HealthSettings
    from feedback.health_drift import DriftCompensation

    dev = load_device_config()
    npc = np.moveaxis(dev.newtons_per_count, -1, 0).reshape(2, -1)
    comp = DriftCompensation(dev.rows, dev.cols, npc, 0.025, HealthSettings())
    rng = np.random.default_rng(0)
    quiet = rng.normal(0.0, 2.0, (2, npc.shape[1]))
    drifting = quiet.copy()
    drifting[1, 43] = 400.0
    no = np.zeros(npc.shape[1], bool)
    out = []
    for name, force in (("open jaw, clean", quiet), ("open jaw, learning", drifting)):
        t0 = time.perf_counter()
        for _ in range(calls):
            comp.learn(force, no, no, 0)
        out.append(f"{name} {(time.perf_counter() - t0) / calls * 1e6:.0f} us")
    t0 = time.perf_counter()
    for _ in range(calls):
        comp.learn(quiet, no, no, 100)
    out.append(f"grasped (skipped) {(time.perf_counter() - t0) / calls * 1e6:.1f} us")
    return "learn() per hop: " + ", ".join(out) + f"; load {os.getloadavg()[0]:.1f}"


if __name__ == "__main__":
    main()
