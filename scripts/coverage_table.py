"""How often a reading's 95 % interval holds the truth, over phantoms the calibration never saw.

For each phantom: ``palpate simulate`` (repeating grasps, the simulated device as
shipped: films a few percent apart, its jaw encoder's own offset) and
``palpate analyze --json``; each taxel that read is scored against the modulus
at its centre at the surface the pillars press (``Phantom.modulus_at``, depth 0):
the truth a surgeon means by "what is under this taxel". Printed: per window
(``export --per window``: what each reading's 95 % interval promises) the share
holding the truth, overall and among the windows not flagged apparent (a contrast
edge under the taxel: its interval spans its neighbours'); per taxel (``analyze``:
the median reading and the median interval) the taxels read, the share holding
the truth, and how many are apparent. docs/simulator.md ("Intervals that
predict") quotes it.

    .venv/bin/python scripts/coverage_table.py [--quick]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from devices.types import DeviceInfo  # noqa: E402
from sim.phantoms import parse_phantom  # noqa: E402
from sim.taxel_field import taxel_positions_mm  # noqa: E402

SIZE = [60.0, 30.0]
JAW = (31.0, 15.2)  # off the taxel grid of any inclusion centre below


def _disc(centre, radius, modulus, **depth):
    return {"shape": "disc", "center_mm": list(centre), "radius_mm": radius, "modulus_kpa": modulus, **depth}


PHANTOMS = [
    ("uniform 4 kPa, 2.2 mm", 4.0, 2.2, []),
    ("uniform 17 kPa, 7 mm", 17.0, 7.0, []),
    ("uniform 42 kPa, 4.4 mm", 42.0, 4.4, []),
    ("uniform 95 kPa, 1.2 mm", 95.0, 1.2, []),
    ("uniform 210 kPa, 3.3 mm", 210.0, 3.3, []),
    ("disc 90 in 15 kPa at the surface, 3 mm", 15.0, 3.0, [_disc((33.4, 14.1), 2.6, 90.0)]),
    ("disc 40 in 8 kPa at the surface, 6 mm", 8.0, 6.0, [_disc((28.7, 16.3), 3.4, 40.0)]),
    ("ellipse 25 in 5 kPa, 4 mm", 5.0, 4.0, [{"shape": "ellipse", "center_mm": [32.0, 15.0],
                                             "semi_axes_mm": [5.0, 2.0], "angle_deg": 35.0, "modulus_kpa": 25.0}]),
    ("lump 60 in 6 kPa 2 mm deep, 8 mm", 6.0, 8.0, [_disc((31.5, 15.0), 3.0, 60.0, depth_mm=2.0, height_mm=3.0)]),
    ("sphere 50 in 10 kPa 1 mm deep, 6 mm", 10.0, 6.0, [{"shape": "sphere", "center_mm": [30.5, 14.5],
                                                        "radius_mm": 2.0, "modulus_kpa": 50.0, "depth_mm": 1.0}]),
]


def run(palpate: str, name: str, modulus: float, thickness: float, inclusions, work: Path, seed: int):
    doc = {"name": "p", "thickness_mm": thickness, "size_mm": SIZE, "modulus_kpa": modulus,
           "inclusions": inclusions}
    phantom = parse_phantom(doc)
    path = work / f"p{seed}.toml"
    lines = ['name = "p"', f"thickness_mm = {thickness!r}", f"size_mm = {SIZE!r}", f"modulus_kpa = {modulus!r}"]
    for inc in inclusions:
        lines.append("[[inclusions]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in inc.items()]
    path.write_text("\n".join(lines) + "\n")
    log = work / f"p{seed}.mcap"
    subprocess.run([palpate, "simulate", "--tissue", str(path), "--position-mm", *map(str, JAW), "--duration", "5",
                    "--seed", str(seed), "--out", str(log)], check=True, capture_output=True)
    out = json.loads(subprocess.run([palpate, "analyze", str(log), "--json"], check=True, capture_output=True,
                                    text=True).stdout)
    x, y = taxel_positions_mm(DeviceInfo(16, 8, 1000.0, (1e-6, 1e-5), 1.0, "x"), *JAW)
    truth = phantom.modulus_at(x, y)
    table = work / f"p{seed}.csv"
    subprocess.run([palpate, "export", str(log), "--csv", str(table), "--per", "window"], check=True,
                   capture_output=True)
    windows = windows_held = plain_windows = plain_windows_held = 0
    with table.open() as f:
        for w in csv.DictReader(f):
            if not w["modulus_kpa"] or w["held_age_s"]:
                continue
            e = truth[int(w["row"]), int(w["col"])]
            ok = float(w["lo_kpa"]) <= e <= float(w["hi_kpa"])
            windows += 1
            windows_held += ok
            if w["apparent"] == "0":
                plain_windows += 1
                plain_windows_held += ok
    read = held = apparent = held_plain = plain = 0
    for t in out["taxels"]:
        if t["modulus_kpa"] is None:
            continue
        e = truth[t["row"], t["col"]]
        ok = t["lo_kpa"] <= e <= t["hi_kpa"]
        read += 1
        held += ok
        if t["apparent"]:
            apparent += 1
        else:
            plain += 1
            held_plain += ok
    return windows, windows_held, plain_windows, plain_windows_held, read, held, apparent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first three phantoms only")
    args = ap.parse_args(argv)
    palpate = str(Path(sys.executable).with_name("palpate"))
    work = Path(tempfile.mkdtemp(prefix="palpate-coverage-"))
    total = np.zeros(7, int)
    print("| phantom | windows: interval holds the truth | not apparent | taxels read | taxels: holds the truth "
          "| apparent taxels |")
    print("|---|---|---|---|---|---|")

    def line(name, row):
        windows, windows_held, plain, plain_held, read, held, apparent = row
        print(f"| {name} | {windows_held / windows:.1%} of {windows} | {plain_held / plain:.1%} | {read} | "
              f"{held / read:.1%} | {apparent} |")

    for seed, (name, modulus, thickness, inclusions) in enumerate(PHANTOMS[:3] if args.quick else PHANTOMS):
        row = run(palpate, name, modulus, thickness, inclusions, work, seed + 20)
        total += row
        line(name, row)
    line("all", total)
    return 0


if __name__ == "__main__":
    sys.exit(main())
