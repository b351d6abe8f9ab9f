"""Buried lumps through the command line: simulate -> analyze --json on phantoms no shipped file has.

The force ratio on the 1 mm face senses the surface; the pressure contrast senses what lies below.
A 60 kPa cylinder (r 3 mm, h 3 mm) in 6 kPa tissue 12 mm thick, off the jaw's centre and off the
taxel grid: 2 mm below the surface it raises the buried-lump alert over an ordinary surface and
the contrast's centroid lies within 2 mm of its centre; at the surface it is the stiff spot (a
stiff surface), never a buried lump. What would catch a wrong answer: a reference fitted by least
squares (the lump would pull it up and fall below the threshold), one without the jaw's rim (the
rim would be a lump on uniform tissue), a map shifted or mirrored (the centroid would leave the
lump), a surface lump labelled buried (the surface check inverted), the wedge or the thickness
gradient left in the reference's residual (a lump at the jaw's tip).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from devices.types import DeviceInfo
from resources import resource_path
from sim.taxel_field import taxel_positions_mm

PALPATE = str(Path(sys.executable).with_name("palpate"))
LUMP_MM = (31.3, 14.4)
JAW_MM = (30.0, 15.0)


def _analyze(tmp_path: Path, phantom: str, jaw_mm, *extra: str) -> dict:
    ph = tmp_path / "phantom.toml"
    ph.write_text(phantom)
    log = tmp_path / "run.mcap"
    log.unlink(missing_ok=True)
    subprocess.run([PALPATE, "simulate", "--tissue", str(ph), "--position-mm", *map(str, jaw_mm), "--seed", "5",
                    "--out", str(log), *extra], check=True, capture_output=True)
    return json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True, capture_output=True,
                                     text=True).stdout)


def _lump(depth_mm: float) -> str:
    return ('name = "lump"\nthickness_mm = 12.0\nsize_mm = [60.0, 30.0]\nmodulus_kpa = 6.0\n'
            f'[[inclusions]]\nshape = "disc"\ncenter_mm = [{LUMP_MM[0]}, {LUMP_MM[1]}]\nradius_mm = 3.0\n'
            f'modulus_kpa = 60.0\ndepth_mm = {depth_mm}\nheight_mm = 3.0\n')


def _contrast(doc: dict) -> np.ndarray:
    c = np.full((16, 8), np.nan)
    for t in doc["taxels"]:
        if t["pressure_contrast"] is not None:
            c[t["row"], t["col"]] = t["pressure_contrast"]
    return c


def _raised(doc: dict, kind: str) -> list[dict]:
    return [a for a in doc["alerts"] if a["kind"] == kind and a["state"] == "raised"]


def test_a_buried_lump_is_found_where_it_is_over_an_ordinary_surface(tmp_path):
    doc = _analyze(tmp_path, _lump(2.0), JAW_MM, "--duration", "4")
    lumps = _raised(doc, "buried_lump")
    assert lumps and "over an ordinary surface" in lumps[0]["message"], doc["alerts"]
    assert not _raised(doc, "stiff_spot")
    c = _contrast(doc)
    x, y = taxel_positions_mm(DeviceInfo(16, 8, 1000.0, (1.0, 1.0), 1.0, "x"), *JAW_MM)
    w = np.where(c >= 1.15, c - 1.0, 0.0)
    centroid = ((x * w).sum() / w.sum(), (y * w).sum() / w.sum())
    assert np.hypot(centroid[0] - LUMP_MM[0], centroid[1] - LUMP_MM[1]) <= 2.0, centroid
    # the alert's own taxels hold the lump's centre's taxel
    near = np.unravel_index(np.argmin(np.hypot(x - LUMP_MM[0], y - LUMP_MM[1])), x.shape)
    assert list(map(int, near)) in lumps[0]["taxels"]
    assert 1.25 <= np.nanmax(c) <= 2.3  # the independent solution on a wide face: 2.02x at 2 mm


def test_the_same_lump_at_the_surface_is_a_stiff_surface_not_a_buried_lump(tmp_path):
    doc = _analyze(tmp_path, _lump(0.0), JAW_MM, "--duration", "4")
    spots = _raised(doc, "stiff_spot")
    assert spots and "a stiff surface (the force ratio)" in spots[0]["message"], doc["alerts"]
    assert not _raised(doc, "buried_lump"), doc["alerts"]


def test_a_static_grasp_finds_it_too(tmp_path):
    """No vibration: the close gives the ratio a few windows (held since), the contrast needs none."""
    doc = _analyze(tmp_path, _lump(2.0), JAW_MM, "--duration", "4", "--hold", "--vibration-n", "0")
    lumps = _raised(doc, "buried_lump")
    assert lumps and "buried lump: pressure" in lumps[0]["message"], doc["alerts"]
    x, y = taxel_positions_mm(DeviceInfo(16, 8, 1000.0, (1.0, 1.0), 1.0, "x"), *JAW_MM)
    near = np.unravel_index(np.argmin(np.hypot(x - LUMP_MM[0], y - LUMP_MM[1])), x.shape)
    assert list(map(int, near)) in lumps[0]["taxels"]


@pytest.mark.parametrize("jaw_mm", [(20.0, 10.0), (3.0, 10.0)], ids=["middle", "tissue-edge"])
def test_uniform_tissue_with_a_gradient_under_a_hinged_jaw_raises_no_lump(tmp_path, jaw_mm):
    hinged = tmp_path / "hinged.toml"
    hinged.write_text(resource_path("devices", "default.toml").read_text().replace(
        "gap_sd_mm = 0.05", "gap_sd_mm = 0.05\nhinge_mm = 20.0"))
    sheet = ('name = "wedge"\nthickness_mm = 6.0\nsize_mm = [40.0, 20.0]\nmodulus_kpa = 8.0\n'
             'thickness_gradient = [0.12, 0.08]\n')
    doc = _analyze(tmp_path, sheet, jaw_mm, "--duration", "8", "--device-file", str(hinged))
    assert not _raised(doc, "buried_lump"), doc["alerts"]
    c = _contrast(doc)
    assert np.isfinite(c).sum() >= 80
    assert np.nanmax(c) < 1.12 and np.nanmin(c) > 0.85


def test_a_pulsing_vessel_stays_a_vessel(tmp_path):
    """The artery lies against the jaw through the sheet: its surface reads stiff, and the fat beside it
    carries too little to be in contact. Before the surface's baseline was the stiff spot's lower
    quartile, the vessel's own readings were the median and its edge taxels read as buried lumps."""
    log = tmp_path / "artery.mcap"
    subprocess.run([PALPATE, "simulate", "--tissue", "artery-under-fat", "--position-mm", "32", "15",
                    "--duration", "8", "--out", str(log)], check=True, capture_output=True)
    doc = json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True, capture_output=True,
                                    text=True).stdout)
    assert _raised(doc, "vessel"), doc["alerts"]
    assert not _raised(doc, "buried_lump"), doc["alerts"]
