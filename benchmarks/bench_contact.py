"""Cost of the contact model's solve (sim/contact.py), beside the simulator's own frames.

    python -m benchmarks.bench_contact  (or python -m benchmarks.run contact)

A 16 x 8 jaw on a 90 kPa disc in 15 kPa tissue, 4 mm thick: one sparse solve at
1, 2, 4 (the simulator's) and 8 cells per taxel; a move of the jaw (a new
position: new loads, solved once and kept while the jaw stays); and, as the
baseline in the same process, one second of frames from the simulator at a
position already solved (what a held grasp costs). Printed: milliseconds, and
each as a ratio to the baseline. Best of REPEATS.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REPEATS = 5
DISC = {"name": "disc", "thickness_mm": 4.0, "size_mm": [60.0, 30.0], "modulus_kpa": 15.0,
        "inclusions": [{"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0, "modulus_kpa": 90.0}]}


def _best(fn) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    from sim.contact import FaceGeometry, cell_centres_mm, solve_contact
    from sim.forward import TissueSimulator
    from sim.phantoms import parse_phantom

    face = FaceGeometry(16, 8, 1.0, 11.6, 24.0, 2.6)
    sim = TissueSimulator(parse_phantom(DISC), position_mm=(30.0, 15.0))
    sim.generate(1000)  # the loads of this position solved and cached
    rate = sim.info.sample_rate_hz
    baseline = _best(lambda: sim.generate(int(rate)))
    print(f"# 16x8 jaw, 90 kPa disc in 15 kPa, 4 mm; best of {REPEATS}; baseline: 1 s of frames at a solved "
          f"position, {baseline * 1e3:.1f} ms")
    for n in (1, 2, 4, 8):
        x, y = cell_centres_mm(16, 8, 1.0, n, 0.0, 0.0)
        xx, yy = np.meshgrid(x, y, indexing="ij")
        field = np.where(xx**2 + yy**2 <= 9.0, 90.0, 15.0)
        t = _best(lambda field=field: solve_contact(field, 4.0, face))
        print(f"solve, {n} x {n} cells per taxel ({field.size} cells): {t * 1e3:.1f} ms "
              f"(ratio {t / baseline:.3f} vs baseline)")
    xs = iter(np.linspace(20.0, 40.0, REPEATS * 2))

    def move():
        sim.set_position(next(xs), 15.0)
        sim.generate(1)  # the first frame there solves the new position's loads

    t = _best(move)
    print(f"move the jaw (new position: loads solved, first frame): {t * 1e3:.1f} ms "
          f"(ratio {t / baseline:.3f} vs baseline)")


if __name__ == "__main__":
    main()
