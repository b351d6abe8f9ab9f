"""``palpate train``: a scripted session through the real simulator and scorer, stored per trainee."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def train(*args):
    proc = palpate("train", *args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_a_scripted_session_feels_the_tumour_and_scores_the_marks():
    # liver-tumour: a 60 kPa disc of radius 2.5 mm at (20, 12) in 6 kPa liver
    r = train("--scenario", "liver-tumour", "--trainee", "Ann Lee",
              "--palpate", "45,12;20,12", "--mark", "21,12.5;50,5")
    far, over = r["palpations"]
    assert far["position_mm"] == [45.0, 12.0] and over["position_mm"] == [20.0, 12.0]
    assert far["stiffest_kpa"] == pytest.approx(6.0, rel=0.25)  # only liver under the jaw
    assert over["stiffest_kpa"] == pytest.approx(60.0, rel=0.25)
    assert over["stiff_spot_alert"] and not far["stiff_spot_alert"]
    r_, c_ = over["stiffest_taxel"]  # the jaw is centred on the disc: a middle taxel
    assert 6 <= r_ <= 9 and 2 <= c_ <= 5
    assert 5.0 < over["max_grasp_force_n"] < 8.0  # the scenario's 6 N squeeze
    assert (r["hits"], r["misses"], r["false_marks"]) == (1, 0, 1)
    assert r["localisation_error_mm"] == pytest.approx(math.hypot(1.0, 0.5))
    assert r["grasps"] == 2 and r["time_taken_s"] == pytest.approx(2 * 2.8)  # simulated time
    assert r["trainee"] == "Ann Lee" and r["stored"] is True and r["scenario"] == "liver-tumour"


def test_scores_are_kept_per_trainee_oldest_first():
    train("--scenario", "liver-tumour", "--trainee", "Bo", "--palpate", "20,12", "--mark", "35,20")
    train("--scenario", "liver-tumour", "--trainee", "bo", "--palpate", "20,12", "--mark", "20,12")
    train("--scenario", "bowel-tumour", "--trainee", "Cy")
    trainees = json.loads(palpate("library", "trainees", "--json").stdout)["trainees"]
    assert [(t["name"], t["sessions"]) for t in trainees] == [("Bo", 2), ("Cy", 1)]
    scores = json.loads(palpate("library", "scores", "--trainee", "BO", "--json").stdout)["scores"]
    assert [(s["hits"], s["false_marks"], s["via"]) for s in scores] == [(0, 1, "train"), (1, 0, "train")]
    assert scores[1]["localisation_error_mm"] == pytest.approx(0.0, abs=1e-9)
    assert scores[0]["localisation_error_mm"] is None  # no hits: no error
    cy = json.loads(palpate("library", "scores", "--trainee", "Cy", "--json").stdout)["scores"]
    assert cy[0]["scenario"] == "bowel-tumour" and cy[0]["misses"] >= 1 and cy[0]["grasps"] == 0
    text = palpate("library", "trainees").stdout
    assert "Bo: 2 session(s)" in text


@pytest.mark.parametrize("args, needle", [
    (["--scenario", "liver-tumour", "--trainee", "A", "--palpate", "20;12"], "--palpate"),
    (["--scenario", "liver-tumour", "--trainee", "A", "--mark", "1,nan"], "--mark"),
    (["--scenario", "liver-tumour", "--trainee", "A", "--mark", "1,2,3"], "--mark"),
    (["--scenario", "no-such", "--trainee", "A"], "no-such"),
    (["--scenario", "liver-tumour", "--trainee", "   "], "trainee"),
])
def test_bad_scripts_are_one_line_errors(args, needle):
    proc = palpate("train", *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert json.loads(palpate("library", "trainees", "--json").stdout)["trainees"] == []
