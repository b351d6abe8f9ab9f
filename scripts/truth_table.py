"""Truth against reading: uniform sheets of known modulus and thickness through the real command line.

For each modulus and thickness writes a uniform phantom, records it with
``palpate simulate`` (the default repeating grasp unless --hold), and reads it
back with ``palpate analyze --json`` (per-taxel median modulus and interval) and
``palpate export --per window`` (the raw force ratio of every window that gave
a reading). Prints the markdown table of docs/simulator.md ("Truth against
reading"). None of the moduli is one the shipped calibration was made from
(scripts/make_sim_calibration.py: 1.5, 3, 8, 20, 50, 120, 300 kPa at 1.5, 3
and 6 mm).

    .venv/bin/python scripts/truth_table.py             # about 4 minutes
    .venv/bin/python scripts/truth_table.py --hold --duration 3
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

MODULI_KPA = (5.0, 12.0, 35.0, 75.0, 150.0)
THICKNESSES_MM = (2.5, 3.0, 4.5, 6.0)


def palpate(*args: str) -> str:
    exe = str(Path(sys.executable).with_name("palpate"))
    return subprocess.run([exe, *args], check=True, capture_output=True, text=True).stdout


def row(work: Path, modulus: float, thickness: float, hold: bool, duration: float, seed: int) -> dict:
    name = f"sheet-{modulus:g}kpa-{thickness:g}mm"
    tissue = work / f"{name}.toml"
    tissue.write_text(f'name = "{name}"\nthickness_mm = {thickness!r}\nsize_mm = [60.0, 30.0]\n'
                      f"modulus_kpa = {modulus!r}\n", encoding="utf-8")
    log = work / f"{name}.mcap"
    log.unlink(missing_ok=True)
    palpate("simulate", "--tissue", str(tissue), "--position-mm", "30", "15", "--duration", f"{duration:g}",
            "--seed", str(seed), "--out", str(log), *(["--hold"] if hold else []))
    doc = json.loads(palpate("analyze", str(log), "--json"))
    read = [t for t in doc["taxels"] if t["modulus_kpa"] is not None]
    out = work / f"{name}.csv"
    out.unlink(missing_ok=True)
    palpate("export", str(log), "--csv", str(out), "--per", "window")
    with open(out, newline="", encoding="utf-8") as f:
        ratios = [float(r["force_ratio"]) for r in csv.DictReader(f) if r["force_ratio"] and r["modulus_kpa"]]
    m = np.array([t["modulus_kpa"] for t in read])
    lo = np.array([t["lo_kpa"] for t in read])
    hi = np.array([t["hi_kpa"] for t in read])
    thickness_doc = doc.get("thickness") or {}
    return {"modulus": modulus, "thickness": thickness, "taxels": len(read),
            "ratio": float(np.median(ratios)) if ratios else float("nan"),
            "read": float(np.median(m)) if m.size else float("nan"),
            "lo": float(np.median(lo)) if m.size else float("nan"),
            "hi": float(np.median(hi)) if m.size else float("nan"),
            "covered": float(np.mean((lo <= modulus) & (modulus <= hi))) if m.size else 0.0,
            "thickness_used": thickness_doc.get("mm")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hold", action="store_true", help="close once and hold instead of repeating grasps")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per sheet (default 5)")
    ap.add_argument("--work", help="directory for phantoms, logs and CSVs (default: a temporary one)")
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="palpate-truth-"))
    work.mkdir(parents=True, exist_ok=True)
    grasp = "one held grasp" if args.hold else "repeating grasps"
    print(f"# palpate simulate ({grasp}, {args.duration:g} s, default 6 N with 1.5 N at 10 Hz), "
          "analyze --json, export --per window")
    print("| E (kPa) | T (mm) | raw ratio | thickness used (mm) | reading (kPa) | error | interval (kPa) "
          "| taxels read | intervals containing E |")
    print("|---|---|---|---|---|---|---|---|---|")
    seed = 1
    for e in MODULI_KPA:
        for t in THICKNESSES_MM:
            r = row(work, e, t, args.hold, args.duration, seed)
            seed += 1
            used = "-" if r["thickness_used"] is None else f"{r['thickness_used']:.2f}"
            print(f"| {e:g} | {t:g} | {r['ratio']:.4f} | {used} | {r['read']:.2f} | "
                  f"{100 * (r['read'] / e - 1):+.1f} % | {r['lo']:.2f}-{r['hi']:.2f} | {r['taxels']}/128 | "
                  f"{100 * r['covered']:.0f} % |", flush=True)
    print(f"# work directory: {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
