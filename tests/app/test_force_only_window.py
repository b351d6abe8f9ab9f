"""A force-only sensor in the window: a pressure map, its contact, and "force only" where a modulus would be.

The panels and the jaw view get maps the real pipeline made of a one-film
device; ``palpate screenshot`` shows a force-only log in Review, as a reviewer
opens one, under Xvfb.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from app.colour_modes import FORCE_ONLY_COLOURS, colour_mode, colours_for
from app.panels import TaxelPanel, contact_text
from devices.types import FrameBlock
from feedback.device_config import parse_device_config
from feedback.pipeline import Pipeline

ROOT = Path(__file__).resolve().parents[2]
PAD = ('[device]\nid = "pad"\nrows = 4\ncols = 3\nfilms = 1\npitch_mm = 2.0\nsample_rate_hz = 100.0\n'
       'volts_per_count = [1e-3]\n[films]\nforce_mv_per_n = 100.0\n[amplifier]\ncoupling = "dc"\n')


def pad_map():
    device = parse_device_config(tomllib.loads(PAD), "pad.toml")
    counts = np.zeros((200, 4, 3, 1), np.int16)
    counts[50:, 1, 1, 0] = 300
    counts[50:, 2, 1, 0] = 100
    n = len(counts)
    maps = Pipeline(device).process(FrameBlock(device.info, counts, np.arange(n), np.arange(n) * 10_000,
                                               np.arange(n) * 0.01))
    return maps[-1]


def test_the_taxel_panel_says_force_only_where_a_modulus_would_be(qtbot):
    panel = TaxelPanel(class_names=["soft", "medium", "hard"])
    qtbot.addWidget(panel)
    m = pad_map()
    panel.show_taxel(m, (1, 1))
    text = {k: v.text() for k, v in panel.labels.items()}
    assert text["modulus"] == "force only: no stiffness"
    assert text["class"] == text["force ratio"] == text["rigid force"] == "-"
    assert text["total force"] == "3.000 N, 750 kPa" and text["contact"] == "yes"
    assert "kPa  [" not in "".join(text.values())  # no modulus interval anywhere


def test_the_contact_line_and_the_pressure_colours():
    m = pad_map()
    assert contact_text(m) == ("contact 8 mm\u00b2, centre of pressure 2.5 / 2.0 mm (along / across); "
                               "peak 3.00 N at row 1, col 1")
    assert colours_for(m, colour_mode("class")) is FORCE_ONLY_COLOURS
    assert colours_for(m, colour_mode("modulus")) is FORCE_ONLY_COLOURS
    rgb = FORCE_ONLY_COLOURS.taxel_rgb(m, 3).reshape(4, 3, 3)
    assert not (rgb[1, 1] == rgb[2, 1]).all()  # 750 and 250 kPa differ
    assert (rgb[0, 0] == rgb[3, 2]).all()  # no contact: one grey
    legend = FORCE_ONLY_COLOURS.legend(["soft"], [""])
    assert legend.log_scale == (1.0, 1000.0) and "force only" in legend.rows[1][1]


def test_a_force_only_log_in_review(tmp_path):
    movie = tmp_path / "m.asf"
    lines = ["ROWS 6", "COLS 4", "ROW_SPACING 2 mm", "COL_SPACING 2 mm", "SECONDS_PER_FRAME 0.01", "UNITS kPa",
             "ASCII_DATA @@", ""]
    for k in range(1, 400):
        lines.append(f"Frame {k}")
        load = 200.0 if 50 <= k < 350 else 0.0
        lines += [",".join(f"{load * (1 + r) * (c == 1):g}" for c in range(4)) for r in range(6)]
        lines.append("")
    movie.write_text("\n".join(lines) + "\n")
    log, png = tmp_path / "m.mcap", tmp_path / "review.png"
    run = [sys.executable, "-m", "app"]
    assert subprocess.run([*run, "import", movie, "--format", "tekscan-ascii", "--out", log], cwd=ROOT,
                          capture_output=True, timeout=120).returncode == 0
    r = subprocess.run([*run, "screenshot", "--source", f"log:{log}", "--out", png, "--after", "2", "--json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000 and '"state": "streaming"' in r.stdout
