"""``palpate import``: Tekscan ASCII movies written here in the vendor's layout, and CSV frames round trip.

The movies are written by ``tekscan_movie`` below from the layout Tekscan's
software exports (header keys, ``ASCII_DATA @@``, ``Frame N`` blocks of
comma-separated rows, ``B`` for a blank sensel); the forces a log holds are
checked against the movie's values converted here, apart from the importer.
"""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from devices.log import DEVICE_ATTACHMENT, open_recording
from feedback.device_config import parse_device_config

ROOT = Path(__file__).resolve().parents[2]
SIMULATE = ("--tissue", "liver-with-tumour", "--position-mm", "30", "15")
KPA = {"kPa": 1.0, "PSI": 6.894757, "mmHg": 0.1333224, "N/cm2": 10.0}


def palpate(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "app", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def tekscan_movie(path, frames: dict[int, np.ndarray], *, spacing=("0.1 cm", "1.5 mm"), spf=0.005, units="kPa",
                  blank=(), sensor="5027", crlf=True):
    """A movie as Tekscan's "Export ASCII" lays it out; ``frames`` frame number -> (rows, cols) values."""
    rows, cols = next(iter(frames.values())).shape
    nl = "\r\n" if crlf else "\n"
    head = ['HARDWARE "Evolution Handle"', "VERSION 7.60-11I", f'SENSOR_TYPE "{sensor}"', f"ROWS {rows}",
            f"COLS {cols}", f"ROW_SPACING {spacing[0]}", f"COL_SPACING {spacing[1]}", "SENSEL_AREA 0.015 cm2",
            "NOISE_THRESHOLD 2", f"SECONDS_PER_FRAME {spf}", f"UNITS {units}", "SATURATION_PRESSURE 1000",
            f"START_FRAME {min(frames)}", f"END_FRAME {max(frames)}", "COMMENTS:", "grasp trial 3", "",
            "ASCII_DATA @@", ""]
    out = [*head]
    for k, v in frames.items():
        out.append(f"Frame {k} (00:00:{(k - 1) * spf:05.2f})")
        for r in range(rows):
            out.append(",".join("B" if (r, c) in blank else f"{v[r, c]:g}" for c in range(cols)))
        out.append("")
    Path(path).write_text(nl.join(out) + nl)


def log_forces(log):
    """The log's frames as newtons per taxel, through its embedded device file."""
    with open_recording(log) as rec:
        device = parse_device_config(__import__("tomllib").loads(rec.attachments[DEVICE_ATTACHMENT].data.decode()),
                                     "embedded")
        counts = np.concatenate([b.counts for b, _t in rec.blocks()]).astype(np.float64)
        times = np.concatenate([t for _b, t in rec.blocks()])
        info, events = rec.info, rec.events
    return counts[..., 0] * device.newtons_per_count[..., 0], times, info, device, events


@pytest.mark.parametrize("units", list(KPA))
def test_a_tekscan_movie_becomes_a_log_of_its_forces(tmp_path, units):
    rng = np.random.default_rng(1)
    frames = {k: np.round(rng.uniform(0, 80, (5, 7)), 1) for k in (1, 2, 3, 5, 6)}  # frame 4 missing
    for v in frames.values():
        v[0, 6] = v[4, 0] = 0.0  # the blank sensels read nothing
    movie = tmp_path / "grasp.asf"
    tekscan_movie(movie, frames, units=units, blank={(0, 6), (4, 0)})
    log = tmp_path / "grasp.mcap"
    r = palpate("import", movie, "--format", "tekscan-ascii", "--out", log)
    assert r.returncode == 0, r.stderr
    assert "5 x 7 sensels of 1 x 1.5 mm, 200 frames/s" in r.stdout
    force, times, info, device, events = log_forces(log)
    area_m2 = 1.0e-3 * 1.5e-3  # ROW_SPACING 0.1 cm, COL_SPACING 1.5 mm
    expected = np.stack(list(frames.values())) * KPA[units] * 1e3 * area_m2
    # a count is a step of the scale chosen for the movie (its peak at about 30000 counts)
    step = np.abs(expected).max() / 30000 * 2
    assert np.abs(force - expected).max() <= step / 2 + 1e-12
    assert info.films == 1 and info.shape == (5, 7, 1) and info.sample_rate_hz == 200.0
    assert info.pitch_mm == pytest.approx(np.sqrt(1.0 * 1.5)) and info.device_id == "tekscan-5027"
    assert device.force_only and device.dc_coupled
    np.testing.assert_allclose(times, [0, 0.005, 0.010, 0.020, 0.025], atol=1e-9)  # the missing frame's gap
    imported = next(e for e in events if e.kind == "import")
    assert imported.data["blank_sensels"] == 2 and sorted(imported.data["blank"]) == [[0, 6], [4, 0]]
    assert imported.data["units"] == units and imported.data["seconds_per_frame"] == 0.005
    info_json = json.loads(palpate("info", log, "--json").stdout)
    assert info_json["device"]["films"] == 1 and info_json["gap_count"] == 1


def test_a_raw_movie_needs_its_newtons_per_count(tmp_path):
    frames = {k: np.full((2, 3), 10.0 * k) for k in range(1, 4)}
    movie = tmp_path / "raw.asf"
    tekscan_movie(movie, frames, units="Raw", spacing=("2 mm", "2 mm"), spf=0.1)
    r = palpate("import", movie, "--format", "tekscan-ascii", "--out", tmp_path / "a.mcap")
    assert r.returncode == 2 and "raw counts: give the force of one count with --newtons-per-count" in r.stderr
    assert not (tmp_path / "a.mcap").exists()
    r = palpate("import", movie, "--format", "tekscan-ascii", "--out", tmp_path / "b.mcap", "--newtons-per-count",
                "0.004")
    assert r.returncode == 0, r.stderr
    force, *_ = log_forces(tmp_path / "b.mcap")
    np.testing.assert_allclose(force[:, 0, 0], [0.04, 0.08, 0.12])


BAD_MOVIES = {
    "a short row": (lambda t: t.replace("\n0,0,1\n", "\n0,1\n", 1), "line 21: 2 values, expected 3 (COLS)"),
    "a frame short of a row": (lambda t: t.replace("2,3,4.5\n\nFrame 2", "\nFrame 2", 1),
                               "frame 1 has 1 rows, expected 2 (ROWS)"),
    "no ROWS": (lambda t: t.replace("ROWS 2\n", ""), "the header (lines 1-"),
    "ROWS too many": (lambda t: t.replace("ROWS 2\n", "ROWS 96\n"), "line 4: ROWS 96: Palpate's arrays have 1 to 64"),
    "a word for a value": (lambda t: t.replace("\n0,0,1\n", "\n0,x,1\n", 1), "line 21: value 2 'x' is not a number"),
    "unknown units": (lambda t: t.replace("UNITS kPa", "UNITS furlongs"), "line 11: UNITS 'furlongs' is none"),
    "no data": (lambda t: t[:t.index("ASCII_DATA")], "no ASCII_DATA @@ line and no Frame line"),
    "frames out of order": (lambda t: t.replace("Frame 2", "Frame 1", 1), "frame 1 after frame 1"),
}


@pytest.mark.parametrize("name", list(BAD_MOVIES))
def test_a_malformed_movie_is_one_line_naming_its_line_and_writes_nothing(tmp_path, name):
    movie = tmp_path / "m.asf"
    tekscan_movie(movie, {1: np.array([[0, 0, 1], [2, 3, 4.5]]), 2: np.array([[0, 0, 1], [2, 3, 4.5]])}, crlf=False)
    change, needle = BAD_MOVIES[name]
    movie.write_text(change(movie.read_text()))
    log = tmp_path / "m.mcap"
    r = palpate("import", movie, "--format", "tekscan-ascii", "--out", log)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"palpate import: error: tekscan file {movie}: ") and needle in r.stderr, r.stderr
    assert not log.exists() and not list(tmp_path.glob(".m.*"))


def test_export_then_import_gives_the_same_frames(tmp_path):
    log = tmp_path / "sim.mcap"
    r = palpate("simulate", "--out", log, *SIMULATE, "--duration", "0.6")
    assert r.returncode == 0, r.stderr
    csv1, csv2, back = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "back.mcap"
    assert palpate("export", log, "--csv", csv1, "--per", "frame").returncode == 0
    with open_recording(log) as rec:
        device = tmp_path / "device.toml"
        device.write_bytes(rec.attachments[DEVICE_ATTACHMENT].data)
        original = rec.read()
    r = palpate("import", csv1, "--format", "csv", "--device-file", device, "--out", back)
    assert r.returncode == 0, r.stderr
    assert palpate("export", back, "--csv", csv2, "--per", "frame").returncode == 0
    assert csv1.read_text() == csv2.read_text()
    with open_recording(back) as rec:
        again = rec.read()
        # the device is the device file's: its id is the file's model, not the simulated instance's serial
        assert rec.info == dataclasses.replace(original.info, device_id=rec.info.device_id)
    np.testing.assert_array_equal(again.counts, original.counts)
    np.testing.assert_array_equal(again.seq, original.seq)
    np.testing.assert_array_equal(again.device_time_us, original.device_time_us)


def test_a_force_only_log_round_trips_through_csv_and_is_analysed_without_a_modulus(tmp_path):
    movie, log = tmp_path / "m.asf", tmp_path / "m.mcap"
    rng = np.random.default_rng(4)
    frames = {k: np.round(rng.uniform(0, 300, (6, 4)), 0) for k in range(1, 200)}
    tekscan_movie(movie, frames, spf=0.01, spacing=("2 mm", "2 mm"))
    assert palpate("import", movie, "--format", "tekscan-ascii", "--out", log).returncode == 0
    csv, back, device = tmp_path / "m.csv", tmp_path / "back.mcap", tmp_path / "d.toml"
    assert palpate("export", log, "--csv", csv, "--per", "frame").returncode == 0
    assert csv.read_text().splitlines()[0].endswith("r5_c3_force_counts")
    with open_recording(log) as rec:
        device.write_bytes(rec.attachments[DEVICE_ATTACHMENT].data)
        original = rec.read()
    assert palpate("import", csv, "--format", "csv", "--device-file", device, "--out", back).returncode == 0
    with open_recording(back) as rec:
        np.testing.assert_array_equal(rec.read().counts, original.counts)
    analysed = palpate("analyze", log, "--json")
    assert analysed.returncode == 0, analysed.stderr
    assert "modulus" not in analysed.stdout and "class" not in analysed.stdout.replace('"classes"', "")
    result = json.loads(analysed.stdout)
    assert result["force_only"] and result["measures"] == "force only"
    assert result["force"]["max_grasp_force_n"] > 0 and result["force"]["max_contact_area_mm2"] > 0
    text = palpate("analyze", log).stdout
    assert "measures force only" in text and "modulus" not in text.replace("no modulus", "")
    windows = tmp_path / "w.csv"
    assert palpate("export", log, "--csv", windows).returncode == 0
    assert windows.read_text().splitlines()[0] == ("t_s,device_time_s,row,col,contact,force_n,pressure_kpa,"
                                                   "pressure_contrast,pressure_contrast_se")  # the contrast needs one film


@pytest.mark.parametrize("change, needle", [
    (lambda lines: lines[:3] + [lines[3] + ",7"] + lines[4:], "line 4: "),
    (lambda lines: lines[:2] + [lines[2].replace(",", ",x", 1)] + lines[3:], "line 3: column 2 "),
    (lambda lines: ["t_s,frame,seq"] + lines[1:], "line 1: the header must begin"),
    (lambda lines: lines[:5] + [lines[5].rsplit(",", 1)[0] + ",40000"] + lines[6:], "is no int16 count"),
])
def test_malformed_csv_frames_are_one_line_naming_the_line(tmp_path, change, needle):
    log = tmp_path / "sim.mcap"
    assert palpate("simulate", "--out", log, *SIMULATE, "--duration", "0.1").returncode == 0
    csv = tmp_path / "f.csv"
    assert palpate("export", log, "--csv", csv, "--per", "frame").returncode == 0
    with open_recording(log) as rec:
        device = tmp_path / "device.toml"
        device.write_bytes(rec.attachments[DEVICE_ATTACHMENT].data)
    csv.write_text("\n".join(change(csv.read_text().splitlines())) + "\n")
    r = palpate("import", csv, "--format", "csv", "--device-file", device, "--out", tmp_path / "x.mcap")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and needle in r.stderr, r.stderr
    assert r.stderr.startswith(f"palpate import: error: csv file {csv}: ")
    assert not (tmp_path / "x.mcap").exists()
