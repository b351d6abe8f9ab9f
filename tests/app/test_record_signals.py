"""``palpate record`` stopped by signals, as a trial engineer's shell and scripts stop it.

Real subprocesses on a machine made busy on purpose (two processes spinning beside it): two
SIGTERMs 50 ms apart, SIGINT, SIGHUP (the terminal closing), ``timeout 8 ... < /dev/null``, and a
signal at any moment of start-up. Every log written must be closed (``palpate info``: complete,
intact) and in the library; a signal before any frame leaves no file at all.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RECORD = [sys.executable, "-m", "app", "record", "--source", "sim:liver-with-tumour"]


@contextlib.contextmanager
def busy_machine(spinners: int = 2):
    """Processes that spin on every core this machine has (2 here): a loaded trial laptop."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(spinners)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait(10)


def start_recording(out: Path) -> subprocess.Popen:
    return subprocess.Popen([*RECORD, "--out", str(out)], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def frames_in(out: Path) -> int:
    """Frames a log being written holds so far (read in recovery mode)."""
    from devices.errors import FileFormatError
    from devices.log import open_recording

    try:
        with open_recording(out) as rec:
            return rec.frames
    except (FileFormatError, OSError):
        return 0


def wait_for_frames(out: Path, proc: subprocess.Popen, frames: int = 300, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and (not out.exists() or frames_in(out) < frames):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    assert frames_in(out) >= frames


def assert_closed_and_indexed(out: Path) -> dict:
    info = subprocess.run([sys.executable, "-m", "app", "info", str(out), "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    d = json.loads(info.stdout)
    assert d["complete"] and d["intact"] and d["frames"] > 0, d
    listed = subprocess.run([sys.executable, "-m", "app", "library", "list", "--json"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert str(out.absolute()) in {e["path"] for e in json.loads(listed.stdout)["logs"]}
    return d


@pytest.mark.parametrize("signals", [("SIGTERM", "SIGTERM"), ("SIGINT",), ("SIGHUP",),
                                     ("SIGINT", "SIGTERM", "SIGHUP")])
def test_signals_close_the_log_however_many(tmp_path, signals):
    out = tmp_path / "signalled.mcap"
    with busy_machine():
        proc = start_recording(out)
        wait_for_frames(out, proc)
        for name in signals:  # 50 ms apart: a second kill while the first is closing the log
            proc.send_signal(getattr(signal, name))
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "wrote" in stdout and "Traceback" not in stderr
    assert_closed_and_indexed(out)


def test_timeout_8_with_stdin_from_dev_null_on_a_busy_machine(tmp_path):
    """What the issue found: 2 of 5 such runs left a log that was not closed."""
    with busy_machine():
        for k in range(3):
            out = tmp_path / f"timed-{k}.mcap"
            proc = subprocess.run(["timeout", "8", *RECORD, "--out", str(out)], cwd=ROOT,
                                  stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=90)
            assert proc.returncode == 124, proc.stderr  # timeout's code: it sent SIGTERM
            assert "Traceback" not in proc.stderr
            # on this busy machine start-up alone (imports, the simulator) can take most of the
            # 8 s: a log once a frame arrived, closed and indexed; before that no file at all
            if out.exists():
                assert_closed_and_indexed(out)
            else:
                assert "nothing recorded" in proc.stderr, proc.stderr


@pytest.mark.parametrize("after_s", [0.3, 1.0, 2.0, 3.5])
def test_a_signal_at_any_moment_of_start_up_leaves_no_torn_log(tmp_path, after_s):
    out = tmp_path / "early.mcap"
    with busy_machine():
        proc = start_recording(out)
        time.sleep(after_s)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _stdout, stderr = proc.communicate(timeout=60)
    assert "Traceback" not in stderr
    if proc.returncode in (-signal.SIGTERM, 143):  # before Python set its handler: nothing opened yet
        assert not out.exists()
    elif out.exists():
        assert proc.returncode == 0, stderr
        info = subprocess.run([sys.executable, "-m", "app", "info", str(out), "--json"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert json.loads(info.stdout)["complete"], info.stdout
    else:
        assert proc.returncode == 130 and "nothing recorded" in stderr, stderr
