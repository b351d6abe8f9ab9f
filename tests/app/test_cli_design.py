"""``palpate design`` as a sensor designer runs it: device files of different pitch, --json, --plot.

What elasticity says and a wrong answer would break: the force ratio's sensing depth is set by the
pillars' pattern, which decays as exp(-2 k_1 z) with k_1 proportional to 1/pitch, so it scales with
the pitch (a depth taken from the tissue's thickness, or the same for every pitch, fails); the
ratio's thickness dependence grows with the pitch (a 1 mm face does not feel the thickness, a
10 mm one does); a larger jaw (the same array at a coarser pitch) finds a buried lump at least as
deep. A device file that is not one is one line naming it.
"""

import json
import subprocess
import sys

import pytest

from resources import resource_path


def palpate(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout)


def _device(tmp_path, pitch_mm: float, rows: int = 8, cols: int = 4):
    text = resource_path("devices", "default.toml").read_text()
    text = (text.replace("rows = 16 ", f"rows = {rows} ").replace("cols = 8 ", f"cols = {cols} ")
            .replace("pitch_mm = 1.0 ", f"pitch_mm = {pitch_mm} "))
    path = tmp_path / f"pitch-{pitch_mm}.toml"
    path.write_text(text.replace('id = "palpate-16x8-default"', f'id = "design-{pitch_mm}mm"'))
    return path


def _report(tmp_path, pitch_mm):
    proc = palpate("design", "--device", str(_device(tmp_path, pitch_mm)), "--json", "--thickness-mm", "8",
                   "--depths-mm", "1", "3", "--radii-mm", "2", "3")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_sensing_depths_order_as_elasticity_says_across_pitch(tmp_path):
    fine, coarse = _report(tmp_path, 1.0), _report(tmp_path, 3.0)
    assert fine["device"]["pitch_mm"] == 1.0 and coarse["device"]["pitch_mm"] == 3.0
    r_fine, r_coarse = fine["sensing_depth_mm"]["force_ratio"], coarse["sensing_depth_mm"]["force_ratio"]
    assert r_coarse == pytest.approx(3.0 * r_fine, rel=1e-9)
    assert 0.15 < r_fine < 0.3  # ln 20 / (2 x 3.832 sqrt(pi)) = 0.221 mm at 1 mm pitch
    # the ratio feels the thickness more at the coarser pitch (first thickness over last)
    def spread(doc):
        row = doc["force_ratio_vs_thickness"]["force_ratio"][1]  # 35 kPa
        return row[0] / row[-1]
    assert spread(fine) == pytest.approx(1.0, abs=0.01) and spread(coarse) > spread(fine)
    # the pressure contrast finds the reference lump at least as deep under the larger jaw
    p_fine, p_coarse = fine["sensing_depth_mm"]["pressure_contrast"], coarse["sensing_depth_mm"]["pressure_contrast"]
    assert p_coarse is not None and (p_fine is None or p_coarse >= p_fine)
    det = fine["detection"]
    assert det["depths_mm"] == [1.0, 3.0] and len(det["smallest_radius_mm"]["pressure_contrast"]) == 2
    assert det["smallest_radius_mm"]["force_ratio"] == [None, None]  # 1 mm down is beyond the ratio's 0.22 mm


def test_the_plot_and_the_table(tmp_path):
    png = tmp_path / "design.png"
    proc = palpate("design", "--device", str(_device(tmp_path, 2.0)), "--plot", str(png), "--thickness-mm", "8",
                   "--depths-mm", "2", "--radii-mm", "3")
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "sensing depth: force ratio 0.44" in proc.stdout  # 2 x 0.2205 mm
    assert "smallest inclusion found" in proc.stdout


def test_a_bad_device_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 'palpate-device-1'\n[device]\nrows = 0\n")
    proc = palpate("design", "--device", str(bad))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "bad.toml" in proc.stderr, proc.stderr
    proc = palpate("design", "--device", str(tmp_path / "missing.toml"))
    assert proc.returncode == 2 and "missing.toml" in proc.stderr and proc.stderr.count("\n") == 1
