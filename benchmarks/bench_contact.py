"""Cost of the contact model (sim/contact.py: the taxel cell and the 3D layer), beside the simulator's frames.

    python -m benchmarks.bench_contact  (or python -m benchmarks.run contact)

What a move of the jaw costs, for the shipped 16 x 8 jaw: the taxel cell's table
for a new thickness (the Dini series, once per thickness and face), the layer
solved at a new position (mesh, factorisation, solve) on a surface disc in
3 mm tissue and on a lump buried 2 mm deep in 8 mm tissue, a variant of a solved
position (a vessel's pulse, stiffened tissue: conjugate gradients on the first
factorisation), and a whole move of the simulated jaw (new loads, first frame), to a new
position and back to one solved before (sim.contact keeps the last 64).
Baseline, in the same process: one second of frames at a position already solved
(what a held grasp costs). Printed: milliseconds, and each as a ratio to the
baseline. Best of REPEATS.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REPEATS = 3
SURFACE = {"name": "disc", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 15.0,
           "inclusions": [{"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0, "modulus_kpa": 90.0}]}
BURIED = {"name": "lump", "thickness_mm": 8.0, "size_mm": [60.0, 30.0], "modulus_kpa": 6.0,
          "inclusions": [{"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0, "modulus_kpa": 60.0,
                          "depth_mm": 2.0, "height_mm": 3.0}]}


def _best(fn) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    from sim.cell import cell_table
    from sim.contact import FaceGeometry, JawContact
    from sim.forward import TissueSimulator
    from sim.phantoms import parse_phantom

    face = FaceGeometry(16, 8, 1.0, 11.6, 24.0, 2.6)
    sim = TissueSimulator(parse_phantom(SURFACE), position_mm=(30.0, 15.0))
    sim.generate(1000)
    rate = sim.info.sample_rate_hz
    baseline = _best(lambda: sim.generate(int(rate)))
    print(f"# 16x8 jaw; best of {REPEATS}; baseline: 1 s of frames at a solved position, {baseline * 1e3:.1f} ms")

    def report(what: str, seconds: float) -> None:
        print(f"{what}: {seconds * 1e3:.1f} ms (ratio {seconds / baseline:.3f} vs baseline)")

    thicknesses = iter(np.linspace(2.0, 7.0, REPEATS))
    report("taxel cell table for a new thickness (161 moduli)",
           _best(lambda: cell_table(float(next(thicknesses)), 1.0, 11.6, 24.0 / 2.6)))
    for label, doc in (("surface disc, 3 mm", SURFACE), ("lump 2 mm deep, 8 mm", BURIED)):
        phantom = parse_phantom(doc)
        xs = iter(np.linspace(28.0, 32.0, REPEATS))
        report(f"layer at a new position, {label}",
               _best(lambda p=phantom, xs=xs: JawContact(p, face, (next(xs), 15.0)).solve()))
        contact = JawContact(phantom, face, (30.0, 15.0))
        contact.solve()
        scales = iter(np.linspace(1.5, 3.0, REPEATS))
        report(f"variant of a solved position (moduli scaled), {label}",
               _best(lambda c=contact, scales=scales: c.solve(scale=float(next(scales)))))
    moves = iter(np.linspace(20.3, 25.7, REPEATS))  # positions not solved before

    def move():
        sim.set_position(next(moves), 15.0)
        sim.generate(1)

    report("move the simulated jaw to a new position (solved, first frame)", _best(move))
    back = iter([30.0] * REPEATS)  # the position the baseline solved: sim.contact kept it
    report("move the simulated jaw back to a solved position",
           _best(lambda: (sim.set_position(next(back), 15.0), sim.generate(1))))


if __name__ == "__main__":
    main()
