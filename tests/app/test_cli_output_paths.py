"""One output-path policy for every command that writes: refused before anything runs, exit 2,
the option named, nothing created, no temporary file left (real subprocesses, real directories)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LOG = ["--tissue", "liver-with-tumour", "--position-mm", "20", "12", "--duration", "0.2"]


def palpate(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("paths") / "small.mcap"
    proc = palpate("simulate", *LOG, "--out", str(path))
    assert proc.returncode == 0, proc.stderr
    return path


def commands(log, out):
    """(flag, argv) of every command that writes, with its output option set to ``out``."""
    cal = ROOT / "resources" / "calibration" / "paper-table3.toml"
    return [
        ("--out", ["record", "--port", "/dev/null", "--duration", "1", "--out", out]),
        ("--out", ["simulate", *LOG, "--out", out]),
        ("--out", ["calibrate", str(cal), "--out", out]),
        ("--csv", ["export", str(log), "--csv", out]),
        ("--out", ["screenshot", "--after", "0", "--out", out]),
        ("--out", ["repair", str(log), "--out", out]),
    ]


def snapshot(d: Path):
    return sorted(p.relative_to(d).as_posix() for p in d.rglob("*"))


@pytest.mark.parametrize("case", ["missing parent", "a directory", "parent is a file"])
def test_bad_output_paths_are_refused_with_no_side_effects(tmp_path, log, case):
    work = tmp_path / "work"
    work.mkdir()
    (work / "adir").mkdir()
    (work / "afile").write_text("keep me")
    suffix = {"record": ".mcap", "simulate": ".mcap", "calibrate": ".toml", "export": ".csv",
              "screenshot": ".png", "repair": ".mcap"}
    before = snapshot(work)
    for flag, argv in commands(log, "PLACEHOLDER"):
        name = "x" + suffix[argv[0]]
        out = {"missing parent": work / "nonexist" / name, "a directory": work / "adir",
               "parent is a file": work / "afile" / name}[case]
        argv = [str(out) if a == "PLACEHOLDER" else a for a in argv]
        proc = palpate(*argv)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, (argv, proc.stdout, proc.stderr)
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert f"{flag} {out}" in lines[0], lines[0]
        if case == "missing parent":
            assert f"directory {out.parent} does not exist" in lines[0]
        elif case == "a directory":
            assert "is a directory" in lines[0]
        else:
            assert f"directory {out.parent} is not a directory" in lines[0]
        assert snapshot(work) == before, argv  # nothing created, nothing left behind
        assert (work / "afile").read_text() == "keep me"
    assert not Path("/nonexist").exists()


@pytest.mark.parametrize("name", ["trial", "trial.log", "trial.mcap.part", "TRIAL.MCAP.bak"])
def test_every_command_that_writes_a_log_wants_an_mcap_name(tmp_path, log, name):
    """record, simulate and repair: a log that is not named *.mcap (a directory-like name, another
    suffix) is refused before anything runs; the window's recordings are always named so."""
    for flag, argv in commands(log, str(tmp_path / name)):
        if argv[0] not in ("record", "simulate", "repair"):
            continue
        proc = palpate(*argv)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (argv, proc.stderr)
        assert f"{flag} {tmp_path / name}: the file name must end in .mcap" in lines[0], lines[0]
        assert not (tmp_path / name).exists()


def test_a_failing_write_leaves_the_old_file_and_no_temporary(tmp_path):
    """calibrate onto an existing file with data that fails: the old file stays, nothing else."""
    bad = tmp_path / "bad-data.toml"
    bad.write_text("this is not = calibration data\n")
    out = tmp_path / "cal.toml"
    out.write_text("old calibration\n")
    proc = palpate("calibrate", str(bad), "--out", str(out))
    assert proc.returncode == 2 and "bad-data.toml" in proc.stderr
    assert out.read_text() == "old calibration\n"
    assert snapshot(tmp_path) == ["bad-data.toml", "cal.toml"]


def test_good_paths_write_whole_files_and_leave_nothing_else(tmp_path, log):
    cal = ROOT / "resources" / "calibration" / "paper-table3.toml"
    runs = [["calibrate", str(cal), "--out", str(tmp_path / "c.toml")],
            ["export", str(log), "--csv", str(tmp_path / "e.csv"), "--per", "frame"],
            ["repair", str(log), "--out", str(tmp_path / "r.mcap")]]
    for argv in runs:
        proc = palpate(*argv)
        assert proc.returncode == 0, proc.stderr
    assert snapshot(tmp_path) == ["c.toml", "e.csv", "r.mcap"]
    assert (tmp_path / "e.csv").read_text().count("\n") == 201  # header + 200 frames
