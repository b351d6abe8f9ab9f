"""The contact model against independent physics: closed form, mesh convergence, Table 3, spreading."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.contact import FaceGeometry, cell_centres_mm, closed_form_ratio, solve_contact

FACE = FaceGeometry(16, 8, 1.0, 11.6, 24.0, 2.6)
PALPATE = str(Path(sys.executable).with_name("palpate"))


def disc_field(n, inside=90.0, outside=15.0, radius=3.0):
    x, y = cell_centres_mm(16, 8, 1.0, n, 0.0, 0.0)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    return np.where(xx**2 + yy**2 <= radius**2, inside, outside)


@pytest.mark.parametrize("coupling", [0.0, 1.0])
@pytest.mark.parametrize("modulus,thickness", [(5.0, 2.0), (30.0, 3.0), (150.0, 6.0)])
def test_uniform_layer_is_the_closed_form(coupling, modulus, thickness):
    e = np.full((16 * 4, 8 * 4), modulus)
    sol = solve_contact(e, thickness, FACE, coupling)
    np.testing.assert_allclose(sol.force_ratio, closed_form_ratio(modulus, thickness, FACE), rtol=1e-9)
    assert sol.unit_loads()[..., 1].sum() == pytest.approx(1.0)


def test_mesh_refinement_converges():
    centre = [solve_contact(disc_field(n), 4.0, FACE).force_ratio[7:9, 3:5].mean() for n in (1, 2, 4, 8)]
    steps = np.abs(np.diff(centre))
    assert steps[-1] < steps[0] and steps[-1] < 1e-3 * centre[-1]


def test_paper_samples_in_table_3_order():
    # the paper's prototype: one taxel, rigid cylinder r = 1.4 mm, A = 11.6, 3 mm samples
    pitch = float(np.sqrt(np.pi * 1.4**2 * 12.6))
    face = FaceGeometry(1, 1, pitch, 11.6, 24.0, 2.6)
    moduli = {1: 112.15, 2: 17.5, 3: 30.2, 4: 34.5, 5: 26.8, 6: 102.59}  # shipped rubber-sample files
    ratio = {k: solve_contact(np.full((4, 4), e), 3.0, face).force_ratio[0, 0] for k, e in moduli.items()}
    assert sorted(ratio, key=ratio.get, reverse=True) == [1, 6, 4, 3, 5, 2]  # Table 3's order


def test_a_stiff_disc_spreads_its_load_more_under_thicker_tissue():
    area = np.geomspace(1.0, 3000.0, 2000)
    contrast = []
    for t in (2.0, 3.0, 6.0):
        fr = solve_contact(disc_field(4), t, FACE).force_ratio
        curve = closed_form_ratio(area, t, FACE)  # what a calibration on uniform sheets inverts
        apparent = np.interp(fr, curve, area)
        contrast.append(apparent[7:9, 3:5].mean() / np.median(apparent[:2]))
    assert contrast[0] < 6.0 and contrast[0] > contrast[1] > contrast[2]
    # without shear the columns are independent: the full contrast at any depth
    fr0 = solve_contact(disc_field(4), 6.0, FACE, coupling=0.0).force_ratio
    assert fr0[7:9, 3:5].mean() == pytest.approx(float(closed_form_ratio(90.0, 6.0, FACE)), rel=1e-9)


def _simulate_and_analyze(tmp_path, modulus, thickness, extra=""):
    ph = tmp_path / f"u{modulus}-{thickness}.toml"
    ph.write_text(f'name = "u"\nthickness_mm = {thickness}\nsize_mm = [60.0, 30.0]\n'
                  f"modulus_kpa = {modulus}\n{extra}")
    log = tmp_path / f"u{modulus}-{thickness}.mcap"
    subprocess.run([PALPATE, "simulate", "--tissue", str(ph), "--position-mm", "30", "15",
                    "--duration", "2.5", "--hold", "--out", str(log)], check=True, capture_output=True)
    out = subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout), log


@pytest.mark.parametrize("modulus,thickness", [(12.0, 4.5), (75.0, 2.5), (140.0, 5.5)])
def test_uniform_tissue_off_the_calibration_set_reads_true_with_covering_intervals(tmp_path, modulus, thickness):
    doc, _ = _simulate_and_analyze(tmp_path, modulus, thickness)
    taxels = [t for t in doc["taxels"] if t["modulus_kpa"] is not None]
    assert len(taxels) == 128
    read = np.array([t["modulus_kpa"] for t in taxels])
    assert abs(np.median(read) / modulus - 1) < 0.15
    covered = np.mean([t["lo_kpa"] <= modulus <= t["hi_kpa"] for t in taxels])
    assert covered >= 0.95


def test_raw_ratio_falls_with_thickness_while_the_reading_holds(tmp_path):
    from devices.log import open_recording
    from sim.analysis import pipeline_for_recording

    ratios, moduli = [], []
    for t in (2.5, 4.0, 6.0):
        doc, log = _simulate_and_analyze(tmp_path, 40.0, t)
        moduli.append(np.median([x["modulus_kpa"] for x in doc["taxels"]]))
        with open_recording(log) as rec:
            p, _ = pipeline_for_recording(rec)
            maps = [m for b, _t in rec.blocks() for m in p.process(b)]
        ratios.append(np.nanmedian(np.stack([m.force_ratio for m in maps[-20:]])))
    assert ratios[0] > ratios[1] > ratios[2]
    assert all(abs(m / 40.0 - 1) < 0.15 for m in moduli)


@pytest.mark.parametrize("modulus,thickness,hold,beyond", [
    (7.0, 2.2, False, False), (45.0, 3.8, False, False), (110.0, 6.0, False, False),
    (500.0, 2.5, True, True),  # 600 kPa at the 3 mm reference: stiffer than the stiffest sample (450)
    (2.0, 4.0, True, True),  # 1.5 kPa at 3 mm: softer than the softest sample (1.8)
])
def test_off_calibration_sheets_read_true_with_intervals_that_cover_it(tmp_path, modulus, thickness, hold, beyond):
    # the simulated device as shipped: films a few percent apart, corrected by its own equilibration;
    # repeated grasps (jaw lifting off and squeezing the sheet thin) unless held
    ph = tmp_path / "sheet.toml"
    ph.write_text(f'name = "s"\nthickness_mm = {thickness}\nsize_mm = [60.0, 30.0]\nmodulus_kpa = {modulus}\n')
    log = tmp_path / "sheet.mcap"
    subprocess.run([PALPATE, "simulate", "--tissue", str(ph), "--position-mm", "30", "15", "--duration", "4",
                    "--seed", "9", "--out", str(log), *(["--hold"] if hold else [])], check=True, capture_output=True)
    doc = json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True, capture_output=True,
                                    text=True).stdout)
    taxels = [t for t in doc["taxels"] if t["modulus_kpa"] is not None]
    # near the curve's soft end a few taxels' medians may fall off it: then they say so, never a number
    assert len(taxels) >= (120 if modulus < 5 else 128) and all(t["flag"] == "softer than measurable" for t in doc["taxels"]
                                      if t["modulus_kpa"] is None)
    assert abs(np.median([t["modulus_kpa"] for t in taxels]) / modulus - 1) < 0.15
    assert np.mean([t["lo_kpa"] <= modulus <= t["hi_kpa"] for t in taxels]) >= 0.95
    assert np.mean([t["extrapolated"] == beyond for t in taxels]) >= 0.9
