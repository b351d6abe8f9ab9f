"""Headless commands never write the user's settings: ``screenshot --colour modulus`` used to save
the colour and the mode, so the window opened in them next time."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def screenshot(tmp_path, env, *args):
    proc = subprocess.run([sys.executable, "-m", "app", "screenshot", "--source", "sim:liver-with-tumour",
                           "--out", str(tmp_path / "shot.png"), "--after", "0.5", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=180, env=env)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "shot.png").stat().st_size > 1000


def test_screenshot_leaves_a_settings_file_as_it_was(tmp_path):
    settings = tmp_path / "settings.ini"
    settings.write_text("[General]\ncolour_mode=class\nmode=training\nvolume=0.3\n")
    before = settings.read_bytes()
    env = {**os.environ, "PALPATE_SETTINGS": str(settings)}
    screenshot(tmp_path, env, "--colour", "modulus", "--mode", "review", "--camera", "side")
    assert settings.read_bytes() == before


def test_screenshot_creates_no_user_settings(tmp_path):
    """Without PALPATE_SETTINGS Qt would write ~/.config/Palpate/palpate.conf: nothing appears."""
    config = tmp_path / "config"
    env = {k: v for k, v in os.environ.items() if k != "PALPATE_SETTINGS"}
    env.update(XDG_CONFIG_HOME=str(config), HOME=str(tmp_path / "home"))
    screenshot(tmp_path, env, "--colour", "modulus")
    written = [p for p in tmp_path.rglob("*") if "palpate" in p.name.lower()]
    assert not written, written  # (matplotlib may make its own cache there: not settings)
