"""Intervals that predict, through the command line: a reading's 95 % interval holds the truth at the
taxel's centre for at least 90 % of taxels, at a stiff inclusion's edge too (unless flagged apparent).

scripts/coverage_table.py runs ten phantoms for docs/simulator.md; here two of its kind the
calibration never saw. What would catch a wrong answer: intervals from the window's slope alone (a few
tenths of a percent: most would miss), a contrast edge's mixed readings left unflagged (their intervals
hold neither side), a buried lump read in the ratio (the surface would read stiff where it is not).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "coverage_table", Path(__file__).resolve().parents[2] / "scripts" / "coverage_table.py")
coverage = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("coverage_table", coverage)
_SPEC.loader.exec_module(coverage)
PALPATE = str(Path(sys.executable).with_name("palpate"))


@pytest.mark.slow
@pytest.mark.parametrize("modulus,thickness,inclusions", [
    (7.0, 3.5, [coverage._disc((32.6, 14.4), 2.8, 50.0)]),  # a stiff disc at the surface
    (9.0, 7.0, [coverage._disc((30.2, 15.9), 3.0, 70.0, depth_mm=1.5, height_mm=3.0)]),  # a lump below it
])
def test_intervals_hold_the_truth_at_the_taxels_centres(tmp_path, modulus, thickness, inclusions):
    windows, windows_held, plain, plain_held, read, held, apparent = coverage.run(
        PALPATE, "p", modulus, thickness, inclusions, tmp_path, seed=5)
    assert read >= 120
    assert held / read >= 0.90, (held, read, apparent)
    assert plain_held / plain >= 0.88 and windows_held / windows >= 0.85, (plain_held / plain, windows_held / windows)
