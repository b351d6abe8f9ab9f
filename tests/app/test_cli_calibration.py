"""palpate calibrate / classify as a user runs them: a subprocess, real files."""

import json
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from resources import resource_path

PAPER_DATA = str(resource_path("calibration", "paper-table3.toml"))


def palpate(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def assert_one_line_error(proc, needle):
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0] and "Traceback" not in proc.stderr


def test_calibrate_writes_a_file_classify_uses(tmp_path):
    out = tmp_path / "cal.toml"
    proc = palpate("calibrate", PAPER_DATA, "--out", str(out))
    for word in ("s = ", "kappa = ", "RMS ratio error", "measurable range"):
        assert word in proc.stdout
    assert sum(line.split()[0] in "123456" for line in proc.stdout.splitlines() if line.strip()) >= 6
    doc = tomllib.loads(out.read_text())
    assert doc["model_version"] and doc["created"] and "paper-table3" in doc["data_source"]
    assert len(doc["residual"]) == 6
    shipped = tomllib.loads(resource_path("calibration", "paper-prototype.toml").read_text())
    # the same fit to a thousandth of its standard error (scipy releases stop ~1e-4 SE apart along
    # the shallow s-kappa valley; tests/feedback/test_calibration.py)
    se = shipped["fit"]["s_per_kpa_se"]
    assert abs(doc["curve"]["s_per_kpa"] - shipped["curve"]["s_per_kpa"]) <= 1e-3 * se
    rows = json.loads(palpate("classify", "--calibration", str(out), "--ratio", "0.329", "--json").stdout)
    assert 109.8 * 0.85 <= rows[0]["modulus_kpa"] <= 114.5 * 1.15


def test_classify_json_contract():
    rows = json.loads(palpate("classify", "--ratio", "0.0", "0.139", "0.223", "0.329", "1.0",
                              "--ratio-se", "0.01", "--json").stdout)
    assert len(rows) == 5
    for row in rows:
        assert set(row) == {"ratio", "modulus_kpa", "modulus_lo_kpa", "modulus_hi_kpa", "class", "flag",
                            "extrapolated", "thickness_mm", "thickness_law"}
        assert row["thickness_law"] == "none" and row["thickness_mm"] == 3.0  # the shipped device's law
    assert rows[0]["flag"] == "softer than measurable" and rows[0]["class"] is None
    assert rows[0]["modulus_kpa"] is None and rows[0]["modulus_lo_kpa"] is None
    assert rows[-1]["flag"] == "stiffer than measurable" and rows[-1]["modulus_hi_kpa"] is None
    ok = rows[1:4]
    assert all(r["flag"] == "" and isinstance(r["class"], str) for r in ok)
    assert ok[0]["modulus_kpa"] < ok[1]["modulus_kpa"] < ok[2]["modulus_kpa"]
    for r in ok:
        assert r["modulus_lo_kpa"] < r["modulus_kpa"] < r["modulus_hi_kpa"]
        assert all(math.isfinite(r[k]) for k in ("modulus_kpa", "modulus_lo_kpa", "modulus_hi_kpa"))


def test_classify_intervals_carry_the_calibrations_uncertainty_without_ratio_se():
    paper = str(resource_path("calibration", "paper-prototype.toml"))
    bare = json.loads(palpate("classify", "--calibration", paper, "--ratio", "0.2", "--json").stdout)[0]
    # the paper's six samples scatter by 0.033 in ratio about its curve (per degree of freedom, 4 of
    # them: Student's t 2.78): a ratio of 0.2 says "about 40 kPa", and cannot exclude far softer
    assert bare["modulus_lo_kpa"] < 0.5 * bare["modulus_kpa"] and bare["modulus_hi_kpa"] > 2 * bare["modulus_kpa"]
    measured = json.loads(palpate("classify", "--calibration", paper, "--ratio", "0.2", "--ratio-se", "0.01",
                                  "--json").stdout)[0]
    assert measured["modulus_lo_kpa"] <= bare["modulus_lo_kpa"] and measured["modulus_hi_kpa"] > bare["modulus_hi_kpa"]
    # the simulated device's calibration is tight inside its samples and widens beyond them
    inside, beyond = json.loads(palpate("classify", "--ratio", "0.2", "0.99", "--json").stdout)
    assert 1.0 < inside["modulus_hi_kpa"] / inside["modulus_lo_kpa"] < 1.1 and not inside["extrapolated"]
    assert beyond["extrapolated"] and beyond["modulus_hi_kpa"] / beyond["modulus_lo_kpa"] > 10
    # its ratio does not depend on thickness (the calibration measured so): a thicker tissue reads the
    # same, and the thickness's uncertainty adds nothing
    thick = json.loads(palpate("classify", "--ratio", "0.2", "--thickness-mm", "6", "--thickness-sd-mm", "0.6",
                               "--json").stdout)[0]
    assert thick["modulus_kpa"] == pytest.approx(inside["modulus_kpa"], rel=1e-9)
    assert thick["modulus_lo_kpa"] == pytest.approx(inside["modulus_lo_kpa"], rel=1e-9)
    # the paper's calibration, made at one thickness, assumes its law (E proportional to T) and says so
    # in a wider interval (the model-form term: a rectangle from no correction to the full one)
    six = json.loads(palpate("classify", "--calibration", paper, "--ratio", "0.2", "--thickness-mm", "6",
                             "--json").stdout)[0]
    assert six["thickness_law"] == "assumed" and six["modulus_kpa"] == pytest.approx(2 * bare["modulus_kpa"], rel=1e-6)
    assert six["modulus_hi_kpa"] / six["modulus_kpa"] > bare["modulus_hi_kpa"] / bare["modulus_kpa"]


def test_classify_json_is_strict_json():
    text = palpate("classify", "--ratio", "0.01", "0.2", "--json").stdout
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text, parse_constant=lambda name: pytest.fail(f"non-standard JSON constant {name}"))


def test_classify_table_output():
    out = palpate("classify", "--ratio", "0.75", "0.05").stdout
    assert "firm" in out and "softer than measurable" in out and "thickness law: none" in out


@pytest.mark.parametrize("args, needle", [
    (["classify", "--ratio", "1.5"], "--ratio"),
    (["classify", "--ratio", "-0.1"], "--ratio"),
    (["classify", "--ratio", "nan"], "--ratio"),
    (["classify", "--ratio", "0.2", "--ratio-se", "-1"], "--ratio-se"),
    (["classify", "--ratio", "0.2", "0.3", "--ratio-se", "0.1", "0.1", "0.1"], "--ratio-se"),
    (["classify", "--ratio", "0.2", "--calibration", "/no/such/file.toml"], "/no/such/file.toml"),
    (["calibrate", "/no/such/data.toml", "--out", "x.toml"], "/no/such/data.toml"),
])
def test_bad_input_is_one_line_exit_2(args, needle):
    assert_one_line_error(palpate(*args, check=False), needle)


def test_malformed_calibration_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(resource_path("calibration", "default.toml").read_text().replace("s_per_kpa = ", "s_per_kpa = -"))
    assert_one_line_error(palpate("classify", "--ratio", "0.2", "--calibration", str(bad), check=False),
                          "curve.s_per_kpa")
    bad.write_text("format = 'palpate-calibration-1'\n[curve\n")
    assert_one_line_error(palpate("classify", "--ratio", "0.2", "--calibration", str(bad), check=False),
                          "not valid TOML")


def test_malformed_data_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "data.toml"
    bad.write_text(open(PAPER_DATA).read().replace("force_ratio = 0.139", "force_ratio = -0.139"))
    out = tmp_path / "cal.toml"
    assert_one_line_error(palpate("calibrate", str(bad), "--out", str(out), check=False),
                          "sample[1].force_ratio")
    assert not out.exists()



def test_calibrate_does_not_write_over_its_data(tmp_path):
    data = tmp_path / "data.toml"
    data.write_text(open(PAPER_DATA).read())
    before = data.read_bytes()
    assert_one_line_error(palpate("calibrate", str(data), "--out", str(data), check=False), "--out")
    assert data.read_bytes() == before


def test_data_that_cannot_be_fitted_names_the_file(tmp_path):
    bad = tmp_path / "unmeasurable.toml"
    bad.write_text(open(PAPER_DATA).read().replace("ratio_resolution = 0.01", "ratio_resolution = 0.9"))
    out = tmp_path / "cal.toml"
    proc = palpate("calibrate", str(bad), "--out", str(out), check=False)
    assert_one_line_error(proc, str(bad))
    assert "ratio_resolution" in proc.stderr and not out.exists()


def test_model_plot_writes_both_figures(tmp_path):
    target = tmp_path / "fig.png"
    proc = palpate("model", "--plot", str(target), "--lam", "1")
    second = tmp_path / "fig-calibrated.png"
    for path in (target, second):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
        assert str(path) in proc.stdout


@pytest.mark.parametrize("target, needle", [("/no/such/dir/fig.png", "--plot"), ("fig.svg", "--plot")])
def test_model_plot_bad_target_is_one_line_exit_2(target, needle):
    assert_one_line_error(palpate("model", "--plot", target, check=False), needle)


def test_classify_with_a_classes_file(tmp_path):
    classes = tmp_path / "classes.toml"
    classes.write_text('format = "palpate-softness-1"\nhysteresis = 0.0\n'
                       '[[class]]\nname = "low"\nupper_kpa = 50.0\n[[class]]\nname = "high"\n')
    rows = json.loads(palpate("classify", "--classes", str(classes), "--ratio", "0.15", "0.85", "--json").stdout)
    assert [r["class"] for r in rows] == ["low", "high"]
    classes.write_text('format = "palpate-softness-1"\nhysteresis = 0.0\n[[class]]\nname = "only"\n')
    assert_one_line_error(palpate("classify", "--classes", str(classes), "--ratio", "0.2", check=False), "class")


@pytest.mark.parametrize("flag", ["--calibration", "--classes"])
def test_binary_or_directory_files_name_the_file(tmp_path, flag):
    junk = tmp_path / "junk.toml"
    junk.write_bytes(bytes(range(128, 256)))
    for path in (junk, tmp_path):
        proc = palpate("classify", "--ratio", "0.2", flag, str(path), check=False)
        assert_one_line_error(proc, str(path))


def _sheet_log(tmp_path, e, t, *extra):
    ph = tmp_path / f"sheet-{e:g}-{t:g}.toml"
    ph.write_text(f'name = "s"\nthickness_mm = {t}\nsize_mm = [60.0, 30.0]\nmodulus_kpa = {e}\n')
    log = tmp_path / f"sheet-{e:g}-{t:g}.mcap"
    palpate("simulate", "--tissue", str(ph), "--position-mm", "30", "15", "--duration", "1.5", "--hold",
            "--seed", "3", "--out", str(log), *extra)
    return log


def test_calibrate_measures_uniform_tissues_pattern_from_sheet_recordings(tmp_path):
    """[[contrast_sheet]] recordings of uniform sheets under the jaw give the calibration a [contrast]
    pattern; a log recorded with it is analysed on that pattern, and a sheet it was not made from reads
    1 within a few of its errors. What would catch a wrong answer: a pattern not of these sheets (the
    other sheet would keep its rim, 1.1-1.3x on 8 mm of 7 kPa), a misfit of zero, another face's."""
    sheets = [(3.0, 3.0), (40.0, 3.0), (3.0, 10.0), (40.0, 10.0), (12.0, 6.0)]  # kPa, mm: one inside
    for e, t in sheets:
        _sheet_log(tmp_path, e, t)
    data = resource_path("calibration", "paper-table3.toml").read_text() + "".join(
        f'\n[[contrast_sheet]]\nrecording = "sheet-{e:g}-{t:g}.mcap"\nprovenance = "uniform {e:g} kPa, {t:g} mm"\n'
        for e, t in sheets)
    (tmp_path / "data.toml").write_text(data)
    out = tmp_path / "cal.toml"
    proc = palpate("calibrate", str(tmp_path / "data.toml"), "--out", str(out))
    assert "uniform pattern:" in proc.stdout and "of 5 sheets" in proc.stdout, proc.stdout
    doc = tomllib.loads(out.read_text())["contrast"]
    assert doc["sheets"] == 5 and doc["pitch_mm"] == 1.0 and 1 <= len(doc["component"]) <= 5
    # as the jaw gap read them: a soft sheet squeezed a little thinner
    assert all(0.85 * t <= got <= 1.02 * t for (_e, t), got in zip(sheets, doc["thickness_mm"], strict=True))
    misfit = np.asarray(doc["misfit"])
    assert misfit.shape == (16, 8) and 0.0 < misfit.min() and misfit.max() < 0.1
    log = _sheet_log(tmp_path, 7.0, 8.0, "--calibration", str(out))
    got = json.loads(palpate("analyze", str(log), "--json").stdout)
    excess = [abs(math.log(t["pressure_contrast"])) for t in got["taxels"] if t["pressure_contrast"] is not None]
    assert len(excess) == 128
    # five sheets are a coarse grid (one sheet inside the others: its misfit is 6 % at the corners); the
    # sheet between them keeps under 0.15 in log (the rim of 8 mm of 7 kPa is 1.5x the middle's)
    assert max(excess) < 0.15 and max(excess) < 3 * misfit.max()
    assert not [a for a in got["alerts"] if a["kind"] == "buried_lump"]
