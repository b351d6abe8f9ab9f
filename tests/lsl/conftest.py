"""Helpers for the LSL tests: independent outlets and palpate commands as subprocesses.

Every process inherits LSLAPICFG from tests/conftest.py (.ci/lsl-loopback.cfg):
resolution stays on 127.0.0.1.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUTLET = Path(__file__).with_name("pvdf_outlet.py")


def lsl_env() -> dict:
    env = dict(os.environ)
    assert Path(env["LSLAPICFG"]).is_file()
    return env


def start_outlet(name: str, rows: int, cols: int, rate: float, seconds: float, fault: str = ""):
    """An independent PVDF outlet (plain pylsl) in its own process, once it is up."""
    args = [sys.executable, str(OUTLET), name, str(rows), str(cols), str(rate), str(seconds)]
    if fault:
        args += ["--fault", fault]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=lsl_env())
    line = proc.stdout.readline()
    assert line.strip() == "ready", proc.stderr.read()
    return proc


def palpate_popen(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "app", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=lsl_env())


def palpate(*args, check=True, timeout=120) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=lsl_env())
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc
