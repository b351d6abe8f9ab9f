"""The real command line, run as a subprocess."""

import json
import subprocess
import sys

import pytest


def palpate(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_help_lists_commands():
    out = palpate("--help").stdout
    from app.cli import COMMAND_MODULES

    for module in COMMAND_MODULES:
        assert module.rsplit(".", 1)[1] in out


@pytest.mark.parametrize("module", __import__("app.cli", fromlist=["x"]).COMMAND_MODULES)
def test_every_command_has_help(module):
    name = module.rsplit(".", 1)[1]
    proc = palpate(name, "--help")
    assert "usage: palpate " + name in proc.stdout


def test_version_is_the_installed_one_and_every_log_records_it(tmp_path):
    from importlib.metadata import version

    from devices.log import open_recording

    assert palpate("--version").stdout.strip() == f"palpate {version('palpate')}"
    out = tmp_path / "v.mcap"
    palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "20", "12",
            "--duration", "0.1", "--out", str(out))
    with open_recording(out) as rec:
        assert rec.recording_meta["software_version"] == version("palpate")
        assert rec.index.header.library == f"palpate {version('palpate')}"
    assert json.loads(palpate("info", str(out), "--json").stdout)["software"] == \
        f"palpate {version('palpate')}"


def test_model_json_contract():
    out = json.loads(palpate("model", "--area-ratio", "11.6", "--flexibility", "0", "--lam", "0", "1", "--json").stdout)
    assert set(out) >= {"lambda", "force_ratio", "rigid_reaction", "compliant_reaction"}
    assert out["lambda"] == [0.0, 1.0]
    assert out["force_ratio"][0] == pytest.approx(1 / 12.6)
    for r, c in zip(out["rigid_reaction"], out["compliant_reaction"], strict=True):
        assert r + c == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("args, needle", [
    (["model", "--lam", "x"], "--lam"),
    (["model", "--area-ratio", "-1"], "area_ratio"),
    (["model", "--lam", "-3"], "lam"),
    (["model", "--flexibility", "1", "--elements", "99999999999999"], "elements_per_region"),
    (["nosuchcommand"], "nosuchcommand"),
])
def test_user_errors_are_one_line_exit_2(args, needle):
    proc = palpate(*args, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0]
    assert "Traceback" not in proc.stderr
