"""A stiff disc at the surface through the command line: on the 1 mm face the ratio senses the
tissue within a fraction of a millimetre of the face, so the disc reads its own modulus over its
inside, at any sheet thickness, and the stiff region sits on the disc.

simulate -> analyze --json on a phantom no shipped file or calibration sheet has. The contrast is
the median reading of the taxels whose centres lie 0.5 mm or more inside the disc over the median
of those 4 mm or more outside it. What would catch a wrong answer: a thickness correction the
sensor does not need (the background and the disc would be off by T/3 mm), the paper's columns
or a spreading layer standing in for the resolved face (the disc would read below its modulus,
less so under thin tissue), a map shifted by a taxel or mirrored (the stiff region's centroid
would leave the disc's centre).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from devices.types import DeviceInfo
from sim.taxel_field import taxel_positions_mm

PALPATE = str(Path(sys.executable).with_name("palpate"))
DISC_KPA, BACKGROUND_KPA, RADIUS_MM = 72.0, 12.0, 2.6
CENTRE_MM = (33.4, 14.1)  # off the jaw's centre and off the taxel grid
JAW_MM = (31.0, 15.0)


def _readings(tmp_path: Path, thickness: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ph = tmp_path / f"disc-{thickness}.toml"
    ph.write_text(f'name = "d"\nthickness_mm = {thickness}\nsize_mm = [60.0, 30.0]\n'
                  f"modulus_kpa = {BACKGROUND_KPA}\n[[inclusions]]\nshape = \"disc\"\n"
                  f"center_mm = [{CENTRE_MM[0]}, {CENTRE_MM[1]}]\nradius_mm = {RADIUS_MM}\n"
                  f"modulus_kpa = {DISC_KPA}\n")
    log = tmp_path / f"disc-{thickness}.mcap"
    subprocess.run([PALPATE, "simulate", "--tissue", str(ph), "--position-mm", *map(str, JAW_MM),
                    "--duration", "4", "--seed", "3", "--out", str(log)], check=True, capture_output=True)
    doc = json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True,
                                    capture_output=True, text=True).stdout)
    modulus = np.full((16, 8), np.nan)
    for t in doc["taxels"]:
        if t["modulus_kpa"] is not None:
            modulus[t["row"], t["col"]] = t["modulus_kpa"]
    x, y = taxel_positions_mm(DeviceInfo(16, 8, 1000.0, (1.0, 1.0), 1.0, "x"), *JAW_MM)
    distance = np.hypot(x - CENTRE_MM[0], y - CENTRE_MM[1])
    return modulus, distance, doc["thickness"]


def test_a_stiff_disc_reads_its_own_contrast_at_any_thickness_and_sits_where_it_is(tmp_path):
    true_contrast = DISC_KPA / BACKGROUND_KPA
    contrasts = []
    for thickness in (2.5, 5.5):
        modulus, distance, thickness_doc = _readings(tmp_path, thickness)
        assert np.isfinite(modulus).sum() >= 120
        on, off = distance <= RADIUS_MM - 0.5, distance >= RADIUS_MM + 4.0
        assert on.sum() >= 9 and off.sum() >= 20
        background = np.nanmedian(modulus[off])
        assert background == pytest.approx(BACKGROUND_KPA, rel=0.15), thickness_doc
        contrasts.append(np.nanmedian(modulus[on]) / background)
        # the taxels reading above the geometric middle of disc and background centre on the disc
        stiff = modulus > np.sqrt(DISC_KPA * BACKGROUND_KPA)
        x, y = np.nonzero(stiff)
        rows, cols = np.indices(modulus.shape)
        d_peak = distance[stiff].mean()
        assert stiff.sum() >= on.sum() and d_peak <= RADIUS_MM, (thickness, x, y, d_peak)
        centroid = (rows[stiff].mean(), cols[stiff].mean())
        centre = np.unravel_index(np.argmin(distance), distance.shape)
        assert np.hypot(centroid[0] - centre[0], centroid[1] - centre[1]) <= 1.0, (centroid, centre)
    for c in contrasts:
        assert c == pytest.approx(true_contrast, rel=0.15), contrasts
    assert contrasts[1] == pytest.approx(contrasts[0], rel=0.1), contrasts
