"""The library with several writers on a trial day: real processes writing one SQLite file at once,
a writer killed mid-transaction, a full disk, and names and labels no one should type but someone
will. Nothing already in the library is lost; every error is one line."""

from __future__ import annotations

import html
import json
import os
import resource
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from app.library.link import LibraryLink
from app.library.store import Library, LibraryError
from devices.errors import InvalidValueError
from tests.recording_util import synthetic_block, write_log

ROOT = Path(__file__).resolve().parents[2]
SIM = ["--tissue", "liver-with-tumour", "--position-mm", "30", "15", "--duration", "0.3"]
SCORE = {"scenario": "liver-tumour", "hits": 1, "misses": 0, "false_marks": 0,
         "localisation_error_mm": 1.5, "time_taken_s": 30.0, "grasps": 4}


def palpate(*args, env, timeout=180, **kw):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **env}, **kw)


def popen(*args, env):
    return subprocess.Popen([sys.executable, "-m", "app", *args], cwd=ROOT, env={**os.environ, **env},
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def listed(env) -> list[dict]:
    proc = palpate("library", "list", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)["logs"]


def test_the_window_record_simulate_and_a_study_at_once(tmp_path):
    env = {"PALPATE_LIBRARY": str(tmp_path / "lib.sqlite")}
    os.environ["PALPATE_LIBRARY"] = env["PALPATE_LIBRARY"]  # the window's LibraryLink, in this process
    try:
        writers = [popen("record", "--source", "sim:liver-with-tumour", "--duration", "2", "--trial", "T",
                         "--out", str(tmp_path / f"rec-{k}.mcap"), env=env) for k in range(3)]
        writers += [popen("simulate", *SIM, "--seed", str(k), "--trial", "T", "--out",
                          str(tmp_path / f"sim-{k}.mcap"), env=env) for k in range(3)]
        window_errors: list[BaseException] = []

        def window() -> None:  # scores stored and the library list read, as the window does
            link = LibraryLink()
            try:
                for k in range(30):
                    link.add_score("Dr. O'Neil", {**SCORE, "hits": k % 2})
                    link.logs("T")
            except BaseException as exc:  # noqa: BLE001 - reported below
                window_errors.append(exc)

        thread = threading.Thread(target=window)
        thread.start()
        studies = []
        while any(w.poll() is None for w in writers) or thread.is_alive():
            studies.append(palpate("study", "--trial", "T", "--json", env=env))
        thread.join()
        results = [w.communicate(timeout=60) for w in writers]
    finally:
        del os.environ["PALPATE_LIBRARY"]
    assert not window_errors, window_errors
    for w, (_out, err) in zip(writers, results, strict=True):
        assert w.returncode == 0 and "warning" not in err and "Traceback" not in err, err
    for s in studies:  # a study reads while the others write: every log it lists is whole
        assert s.returncode in (0, 2) and "Traceback" not in s.stderr, s.stderr
        assert s.returncode == 0 or "no logs of that trial" in s.stderr, s.stderr
    logs = listed(env)
    assert sorted(Path(e["path"]).name for e in logs) == sorted(
        [f"rec-{k}.mcap" for k in range(3)] + [f"sim-{k}.mcap" for k in range(3)])
    assert all(e["trial"] == "T" and e["status"] == "ok" for e in logs)
    scores = json.loads(palpate("library", "scores", "--trainee", "Dr. O'Neil", "--json", env=env).stdout)
    assert len(scores["scores"]) == 30


HOLD = """
import sys, time
from app.library.store import Library
with Library(sys.argv[1]) as lib:
    with lib._write("test") as conn:
        conn.execute("INSERT INTO trainees (name, added_utc) VALUES ('half-written', 'now')")
        conn.execute("DELETE FROM logs")
        print("inside the transaction", flush=True)
        time.sleep(120)
"""


def test_a_writer_killed_mid_transaction_loses_only_its_transaction(tmp_path):
    lib = tmp_path / "lib.sqlite"
    env = {"PALPATE_LIBRARY": str(lib)}
    logs = [tmp_path / f"kept-{k}.mcap" for k in range(3)]
    for k, log in enumerate(logs):
        write_log(log, synthetic_block(200, seed=k))
    assert palpate("library", "add", *map(str, logs), env=env).returncode == 0
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(lib)], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert holder.stdout.readline().strip() == "inside the transaction"
    os.kill(holder.pid, signal.SIGKILL)  # the library's journal is left behind, hot
    holder.wait(10)
    assert (tmp_path / "lib.sqlite-journal").exists()
    assert len(listed(env)) == 3  # a reader sees the library as it was before the transaction
    assert palpate("library", "trainees", "--json", env=env).stdout.count("half-written") == 0
    more = tmp_path / "after.mcap"
    write_log(more, synthetic_block(100, seed=9))
    assert palpate("library", "add", str(more), env=env).returncode == 0  # the next writer goes on
    assert len(listed(env)) == 4
    with Library(lib) as opened:
        assert opened._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"  # noqa: SLF001


def test_a_full_disk_is_one_line_and_the_library_keeps_what_it_had(tmp_path):
    """A file-size limit stands in for a full disk (SIGXFSZ ignored: writes fail with EFBIG)."""
    lib = tmp_path / "lib.sqlite"
    env = {"PALPATE_LIBRARY": str(lib)}
    first = tmp_path / "first.mcap"
    write_log(first, synthetic_block(100, seed=1))
    assert palpate("library", "add", str(first), env=env).returncode == 0
    big = tmp_path / "big.mcap"  # an entry the disk has no room for: 3000 markers of 1 kB
    with __import__("devices.log", fromlist=["LogWriter"]).LogWriter(big, synthetic_block(1).info) as w:
        w.write_block(synthetic_block(100, seed=2))
        for k in range(3000):
            w.write_event("marker", f"marker {k} " + "x" * 1000)
    limit = lib.stat().st_size + 8192

    def small_disk() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = palpate("library", "add", str(big), env=env, preexec_fn=small_disk)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(lib) in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    # what it had is all there, and the next write (with room) works
    assert [Path(e["path"]).name for e in listed(env)] == ["first.mcap"]
    assert palpate("library", "add", str(big), env=env).returncode == 0
    assert sorted(Path(e["path"]).name for e in listed(env)) == ["big.mcap", "first.mcap"]


HOSTILE = ['O\'Brien "the knife"', "<script>alert('x')</script> & <b>bold</b>",
           "../../etc/passwd", "a\\b/c:d", "x" * 10_000]


@pytest.mark.parametrize("label", HOSTILE)
def test_hostile_labels_are_kept_exactly_and_printed_escaped(tmp_path, label):
    env = {"PALPATE_LIBRARY": str(tmp_path / "lib.sqlite")}
    log = tmp_path / "hostile <b>&'\".mcap"  # the report prints paths too
    proc = palpate("simulate", *SIM, "--trial", label, "--operator", label, "--note", label,
                   "--out", str(log), env=env)
    assert proc.returncode == 0, proc.stderr
    (entry,) = listed(env)
    assert (entry["trial"], entry["operator"], entry["note"]) == (label, label, label)
    assert entry["path"] == str(log)
    text = palpate("library", "list", env=env)
    assert text.returncode == 0 and "Traceback" not in text.stderr
    report = tmp_path / "report.html"
    proc = palpate("study", "--trial", label, "--report", str(report), env=env)
    assert proc.returncode == 0, proc.stderr
    page = report.read_text()
    assert "<script>" not in page and "<b>" not in page  # nothing it prints is markup
    assert html.escape(str(log)) in page and str(log) not in page  # the path, escaped, every time


@pytest.mark.parametrize("name", HOSTILE[:4])
def test_hostile_trainee_names_are_kept_exactly(tmp_path, name, monkeypatch):
    monkeypatch.setenv("PALPATE_LIBRARY", str(tmp_path / "lib.sqlite"))
    link = LibraryLink()
    link.add_score(name, SCORE)
    assert [p.scenario for p in link.progress(name)] == ["liver-tumour"]
    proc = palpate("library", "scores", "--trainee", name, "--json", env={})
    assert proc.returncode == 0 and json.loads(proc.stdout)["trainee"] == name


@pytest.mark.parametrize("name, needle", [("x" * 10_000, "longer than 200"), ("ann\x00e", "control character"),
                                          ("   ", "empty")])
def test_trainee_names_that_cannot_be_one_are_one_line(tmp_path, name, needle, monkeypatch):
    monkeypatch.setenv("PALPATE_LIBRARY", str(tmp_path / "lib.sqlite"))
    with pytest.raises(InvalidValueError, match=needle) as caught:
        LibraryLink().add_score(name, SCORE)
    assert "\n" not in str(caught.value)
    with Library(tmp_path / "lib.sqlite", writable=False) as lib:
        assert lib.trainees() == []


def test_labels_with_a_nul_are_kept_as_they_were_given(tmp_path):
    """A NUL cannot come through argv, but can from the window or a script: stored and read as is."""
    from app.library.entry import read_log_entry

    log = tmp_path / "nul.mcap"
    write_log(log, synthetic_block(100))
    with Library(tmp_path / "lib.sqlite") as lib:
        lib.add_log(read_log_entry(log), trial="a\x00b", operator="<&>", note="x" * 10_000)
        (entry,) = lib.logs()
    assert (entry["trial"], entry["operator"], entry["note"]) == ("a\x00b", "<&>", "x" * 10_000)


def test_a_library_from_a_newer_palpate_is_one_line_everywhere(tmp_path, make_window, qtbot):
    import sqlite3

    from app.backend import Backend

    lib = tmp_path / "lib.sqlite"
    with sqlite3.connect(lib) as c:
        c.execute("PRAGMA user_version = 99")
    env = {"PALPATE_LIBRARY": str(lib)}
    for args in (("library", "list"), ("library", "trainees"), ("study", "--trial", "T")):
        proc = palpate(*args, env=env)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "newer than this Palpate" in lines[0], (args, proc.stderr)
    os.environ["PALPATE_LIBRARY"] = str(lib)
    try:
        with pytest.raises(LibraryError, match="newer than this Palpate"):
            LibraryLink().logs()
        w = make_window(Backend(record_dir=tmp_path), source="sim:liver-with-tumour")
        with pytest.raises(LibraryError, match="newer"):  # the window's action says so (and raises under test)
            w._act(lambda: w.review.logic.library_logs(""))  # noqa: SLF001
        assert "newer than this Palpate" in w.last_error
    finally:
        del os.environ["PALPATE_LIBRARY"]
    with sqlite3.connect(lib) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == 99  # left as it was
        assert c.execute("SELECT count(*) FROM sqlite_master").fetchone()[0] == 0
