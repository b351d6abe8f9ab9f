"""Sheets the calibration never saw, through the command line: the raw ratio against independent
elasticity, readings within 10 % of the truth, and intervals that hold it.

simulate -> analyze --json / export --per window. What would catch a wrong answer: a thickness
correction the device does not need (a 6 mm sheet would read twice its modulus), a cell that is not
elasticity (the raw ratio would leave the independent solution's), intervals from the window's slope
alone (a few percent, missing the truth at the soft end), a coarse device simulated with the default
face (its ratio would not fall with thickness as elasticity says).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from resources import resource_path
from tests.elastic.cell import cell_solution

PALPATE = str(Path(sys.executable).with_name("palpate"))


def _run(*args: str) -> str:
    return subprocess.run([PALPATE, *args], check=True, capture_output=True, text=True).stdout


def _sheet(tmp_path: Path, modulus: float, thickness: float, size=(60.0, 30.0), *extra: str,
           position=(30.0, 15.0)) -> Path:
    ph = tmp_path / f"sheet-{modulus}-{thickness}.toml"
    ph.write_text(f'name = "s"\nthickness_mm = {thickness}\nsize_mm = [{size[0]}, {size[1]}]\n'
                  f"modulus_kpa = {modulus}\n")
    log = tmp_path / f"sheet-{modulus}-{thickness}.mcap"
    _run("simulate", "--tissue", str(ph), "--position-mm", *map(str, position), "--duration", "4",
         "--seed", "9", "--out", str(log), *extra)
    return log


def _raw_ratio(tmp_path: Path, log: Path) -> float:
    table = tmp_path / (log.stem + ".csv")
    _run("export", str(log), "--csv", str(table), "--per", "window")
    with table.open() as f:
        ratios = [float(r["force_ratio"]) for r in csv.DictReader(f) if r["force_ratio"] and not r["held_age_s"]]
    assert len(ratios) > 200
    return float(np.median(ratios))


@pytest.mark.slow
@pytest.mark.parametrize("modulus,thickness,hold,beyond", [
    (7.0, 2.2, False, False), (45.0, 3.8, False, False), (110.0, 6.0, False, False), (13.0, 7.5, False, False),
    (600.0, 2.5, True, True),  # stiffer than the stiffest sample (300 kPa)
    (1.0, 4.0, True, True),  # softer than the softest sample (1.5 kPa)
])
def test_off_calibration_sheets_read_true_with_intervals_that_hold_it(tmp_path, modulus, thickness, hold, beyond):
    # the simulated device as shipped: films a few percent apart, corrected by its own equilibration, its
    # encoder's own offset; repeated grasps (the jaw lifting off and squeezing the sheet thin) unless held
    log = _sheet(tmp_path, modulus, thickness, (60.0, 30.0), *(["--hold"] if hold else []))
    doc = json.loads(_run("analyze", str(log), "--json"))
    assert doc["thickness_law"]["kind"] == "none"
    taxels = [t for t in doc["taxels"] if t["modulus_kpa"] is not None]
    assert len(taxels) >= 120
    assert abs(np.median([t["modulus_kpa"] for t in taxels]) / modulus - 1) < 0.10
    assert np.mean([t["lo_kpa"] <= modulus <= t["hi_kpa"] for t in taxels]) >= 0.95
    assert np.mean([t["extrapolated"] == beyond for t in taxels]) >= 0.9


@pytest.mark.slow
def test_the_raw_ratio_does_not_depend_on_thickness_and_is_elasticitys(tmp_path):
    # the shipped 1 mm face: the pillars' pattern decays within ~0.1 mm of the face
    got = {t: _raw_ratio(tmp_path, _sheet(tmp_path, 25.0, t)) for t in (2.5, 6.0)}
    ref = cell_solution(25.0, 4.0, 1.0).force_ratio
    for ratio in got.values():
        assert ratio == pytest.approx(ref, rel=0.03)
    assert got[2.5] == pytest.approx(got[6.0], rel=0.01)


@pytest.mark.slow
def test_a_coarse_device_files_ratio_falls_with_thickness_as_elasticity_says(tmp_path):
    # a device file of 10 mm pitch (6 x 4 taxels, pillars 3.2 mm across): simulate takes its face
    text = resource_path("devices", "default.toml").read_text()
    coarse = tmp_path / "coarse.toml"
    coarse.write_text(text.replace("pitch_mm = 1.0", "pitch_mm = 10.0").replace("rows = 16", "rows = 6")
                      .replace("cols = 8", "cols = 4").replace('id = "palpate-16x8-default"', 'id = "coarse"'))
    got = {}
    for t in (2.0, 6.0):
        log = _sheet(tmp_path, 35.0, t, (120.0, 80.0), "--device-file", str(coarse), position=(60.0, 40.0))
        got[t] = _raw_ratio(tmp_path, log)
        assert got[t] == pytest.approx(cell_solution(35.0, t, 10.0).force_ratio, rel=0.03), (t, got[t])
    ref = cell_solution(35.0, 2.0, 10.0).force_ratio / cell_solution(35.0, 6.0, 10.0).force_ratio  # 1.135
    assert got[2.0] / got[6.0] == pytest.approx(ref, rel=0.03)
