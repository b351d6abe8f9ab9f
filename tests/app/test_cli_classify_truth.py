"""classify on ratios measured from simulated sheets the calibration never saw: its interval covers the truth.

A user who has a force ratio (from `export --per window`) and a thickness asks
`classify` what it means. The ratio is measured by the real pipeline on frames
from the contact model (which never reads the calibration); the interval comes
from the calibration's own uncertainty and the thickness's, without --ratio-se.
What would catch a wrong answer: an interval that is the curve's slope error
alone (a few percent, missing the truth at the soft end), a thickness correction
the device does not need (its calibration measured none: a 5.5 mm sheet would
read 1.8 times too stiff with the paper's law), a curve sharing the simulator's
numbers by construction (the contract forbids it).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PALPATE = str(Path(sys.executable).with_name("palpate"))


def _palpate(*args: str) -> str:
    return subprocess.run([PALPATE, *args], check=True, capture_output=True, text=True).stdout


@pytest.mark.parametrize("modulus,thickness", [(9.0, 5.5), (55.0, 2.2), (130.0, 4.3)])
def test_classify_of_a_measured_ratio_covers_an_off_calibration_sheets_modulus(tmp_path, modulus, thickness):
    ph = tmp_path / "sheet.toml"
    ph.write_text(f'name = "s"\nthickness_mm = {thickness}\nsize_mm = [60.0, 30.0]\nmodulus_kpa = {modulus}\n')
    log, table = tmp_path / "sheet.mcap", tmp_path / "windows.csv"
    _palpate("simulate", "--tissue", str(ph), "--position-mm", "30", "15", "--duration", "3", "--seed", "4",
             "--out", str(log))
    _palpate("export", str(log), "--csv", str(table), "--per", "window")
    with table.open() as f:
        rows = [r for r in csv.DictReader(f) if r["force_ratio"] and r["modulus_kpa"] and not r["held_age_s"]]
    assert len(rows) > 500  # windows that gave a reading, over all taxels
    ratios = np.array([float(r["force_ratio"]) for r in rows])
    measured_t = float(np.median([float(r["thickness_mm"]) for r in rows]))
    assert measured_t == pytest.approx(thickness, rel=0.02)  # the gap where the jaw touched
    # the sheet's median ratio (noise and each film's leftover gain error average out): the calibration's
    # own uncertainty and the thickness must cover the truth without --ratio-se
    sheet = json.loads(_palpate("classify", "--ratio", f"{float(np.median(ratios)):.6f}",
                                "--thickness-mm", f"{measured_t:.3f}", "--json"))[0]
    # one taxel's median ratio with the scatter of its windows as its error, as a user reads it off the export
    taxel = np.array([float(r["force_ratio"]) for r in rows if (r["row"], r["col"]) == ("7", "3")])
    one = json.loads(_palpate("classify", "--ratio", f"{float(np.median(taxel)):.6f}",
                              "--ratio-se", f"{float(np.std(taxel)):.6f}",
                              "--thickness-mm", f"{measured_t:.3f}", "--json"))[0]
    for got in (sheet, one):
        assert abs(got["modulus_kpa"] / modulus - 1) < 0.15, got
        assert got["modulus_lo_kpa"] <= modulus <= got["modulus_hi_kpa"], got
        assert got["modulus_hi_kpa"] / got["modulus_lo_kpa"] < 1.6, got  # an interval that says something
        assert not got["extrapolated"]
    # the shipped device's ratio does not depend on thickness (its calibration's law is none): without the
    # thickness the reading is the same
    blind = json.loads(_palpate("classify", "--ratio", f"{float(np.median(ratios)):.6f}", "--json"))[0]
    assert blind["thickness_law"] == "none" and blind["modulus_kpa"] == pytest.approx(sheet["modulus_kpa"], rel=1e-9)
