"""What a taxel without a fresh reading says, through the command line: held, touched too lightly, untouched."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

PALPATE = str(Path(sys.executable).with_name("palpate"))


def run(*args):
    proc = subprocess.run([PALPATE, *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def analyze_at(tmp_path, y_mm):
    log = tmp_path / f"artery-{y_mm}.mcap"
    run("simulate", "--tissue", "artery-under-fat", "--position-mm", "30", str(y_mm), "--duration", "4",
        "--out", str(log))
    doc = json.loads(run("analyze", str(log), "--json"))
    return {(t["row"], t["col"]): t for t in doc["taxels"]}, log


def test_artery_under_fat_map_says_the_fat_is_touched_too_lightly_and_air_untouched(tmp_path):
    # centred on the vessel, a grasp of a set force goes where the tissue is stiff: the 40-60 kPa vessel
    # takes it and the 3 kPa fat beside it carries too little to read, though far above the noise
    grid, log = analyze_at(tmp_path, 15)
    # (away from the jaw's rim, where the tissue beyond the jaw loads the fat more)
    fat = [grid[(r, c)] for r in range(1, 5) for c in range(1, 7)]
    assert all(t["flag"] == "in contact, too little load to read" and t["modulus_kpa"] is None for t in fat)
    assert all(t["contact_fraction"] < 0.1 and t["loaded_fraction"] > 0.5 for t in fat)
    vessel = [grid[(r, c)] for r in (9, 10) for c in range(8)]
    assert all(t["flag"] == "" and t["modulus_kpa"] > 30 for t in vessel)
    assert "~" in run("analyze", str(log))
    # over the tissue's edge (y = 0) less of the vessel is under the jaw, so the fat carries enough to be
    # read (as the fat it is), while the three columns over air are touched by nothing
    grid, _ = analyze_at(tmp_path, 0.5)
    air = [grid[(r, c)] for r in range(16) for c in range(3)]
    assert all(t["flag"] == "no reading" and t["loaded_fraction"] == 0.0 for t in air)
    fat = [grid[(r, c)] for r in range(4) for c in range(5, 8)]
    assert abs(np.median([t["modulus_kpa"] for t in fat]) / 3.0 - 1) < 0.15


def test_a_static_grasp_exports_held_readings_with_their_age(tmp_path):
    log = tmp_path / "static.mcap"
    run("simulate", "--tissue", "rubber-sample-3", "--position-mm", "30", "15", "--duration", "4", "--hold",
        "--vibration-n", "0", "--out", str(log))
    out = tmp_path / "w.csv"
    run("export", str(log), "--csv", str(out), "--per", "window")
    with open(out, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["row"] == "8" and r["col"] == "4"]
    held = [r for r in rows if r["held_age_s"]]
    fresh = [r for r in rows if r["modulus_kpa"] and not r["held_age_s"]]
    assert fresh and held and float(held[-1]["t_s"]) > 3.9
    ages = [float(r["held_age_s"]) for r in held]
    assert ages[-1] > 3.0 and ages == sorted(ages)
    assert {r["modulus_kpa"] for r in held} <= {r["modulus_kpa"] for r in fresh}  # a reading repeated
    assert abs(float(held[-1]["thickness_mm"]) - 3.0) < 0.05
    # analyze counts each window once: the held maps do not become readings
    doc = json.loads(run("analyze", str(log), "--json"))
    t = next(x for x in doc["taxels"] if (x["row"], x["col"]) == (8, 4))
    assert t["readings"] == len(fresh) and abs(t["modulus_kpa"] / 30.2 - 1) < 0.15
    assert np.isfinite(t["lo_kpa"])
