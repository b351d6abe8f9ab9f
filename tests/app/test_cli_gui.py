"""The gui and screenshot commands at the command line: defaults, errors, no Qt for --help."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[2]


def run(*args, env=None):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env=env)


def test_no_arguments_opens_the_gui():
    from app.cli import default_command
    assert default_command() == ["gui"]


def test_help_and_parsing_never_load_qt_or_vtk():
    code = ("import sys; from app.cli import build_parser; p = build_parser(); "
            "p.parse_args(['gui', '--source', 'sim:x']); p.parse_args(['screenshot', '--out', 'a.png']); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('PySide6', 'shiboken6', 'vtkmodules', 'vtk')))")
    proc = run("-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_gui_bad_source_is_one_line_exit_2():
    proc = run("-m", "app", "gui", "--source", "usb:3")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--source" in proc.stderr and "sim:NAME" in proc.stderr


def test_gui_without_a_display_says_so(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    env["PALPATE_SETTINGS"] = str(tmp_path / "s.ini")
    proc = run("-m", "app", "gui", env=env)
    assert proc.returncode == 2
    assert "no display" in proc.stderr and "Traceback" not in proc.stderr


def user_env(tmp_path):
    """The environment a user has: no test-only switches, a private settings file."""
    env = {k: v for k, v in os.environ.items() if k != "PALPATE_RAISE_GUI_ERRORS"}
    env["PALPATE_SETTINGS"] = str(tmp_path / "s.ini")
    return env


def test_screenshot_of_a_taxel_outside_the_array_is_refused(tmp_path):
    env = user_env(tmp_path)
    out = tmp_path / "x.png"
    proc = run("-m", "app", "screenshot", "--out", str(out), "--after", "0.5", "--select", "99,99", env=env)
    assert proc.returncode == 2, proc.stderr
    assert "99" in proc.stderr.strip().splitlines()[-1] and "Traceback" not in proc.stderr
    assert not out.exists()


def test_screenshot_of_a_log_its_device_file_does_not_describe_is_refused(tmp_path):
    """A 4x4 log with no device file of its own: no picture of 'no source' saved as if all were well."""
    import numpy as np

    from devices.log import LogWriter
    from devices.types import DeviceInfo, FrameBlock

    info = DeviceInfo(4, 4, 1000.0, (1e-6, 1e-5), 1.0, "other-sensor")
    log = tmp_path / "other.mcap"
    writer = LogWriter(str(log), info)
    n = 500
    writer.write_block(FrameBlock(info, np.zeros((n, 4, 4, 2), np.int16), np.arange(n),
                                  np.arange(n) * 1000, np.arange(n) / 1000.0))
    writer.close()
    env = user_env(tmp_path)
    out = tmp_path / "y.png"
    proc = run("-m", "app", "screenshot", "--source", f"log:{log}", "--out", str(out), "--after", "0.5",
               env=env)
    assert proc.returncode == 2, proc.stderr
    assert "4x4" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_screenshot_says_why_it_plays_no_sound(tmp_path):
    """Not '--no-audio', a flag nobody gave: the status (in the picture and --json) names the reason."""
    out = tmp_path / "x.png"
    proc = run("-m", "app", "screenshot", "--out", str(out), "--after", "0.5", "--json", env=user_env(tmp_path))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["audio"] == "audio off (a screenshot plays no sound)"
    assert out.stat().st_size > 0
