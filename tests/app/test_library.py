"""The library as a user meets it: logs that simulate and record write are indexed, listed, found
again when moved, shown as missing when gone; a broken library never costs a recording."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from devices.emulator import Emulator
from tests.recording_util import synthetic_block, write_log

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, env=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


def simulate(out, *extra, seed=0, env=None):
    proc = palpate("simulate", "--tissue", "liver-with-tumour", "--position-mm", "20", "12",
                   "--duration", "0.3", "--seed", str(seed), "--out", str(out), *extra, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc


def listed(*args, env=None):
    proc = palpate("library", "list", "--json", *args, env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def listed_here(capsys, *args):
    """``library list --json`` in this process (the filters' variants; the CLI is run above)."""
    from app.cli import main

    capsys.readouterr()
    assert main(["library", "list", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_every_log_simulate_writes_is_listed_in_the_user_data_dir(tmp_path, capsys, monkeypatch):
    xdg = tmp_path / "fresh-xdg"
    env = {"XDG_DATA_HOME": str(xdg)}
    outs = [tmp_path / f"s{k}.mcap" for k in range(3)]
    simulate(outs[0], "--trial", "T-7", "--operator", "Dr  Ng", "--note", "left lobe", env=env)
    simulate(outs[1], seed=1, env=env)
    simulate(outs[2], "--trial", "T-8", seed=2, env=env)
    data = listed(env=env)
    assert data["library"] == str(xdg / "palpate" / "library.sqlite")
    assert (xdg / "palpate" / "library.sqlite").is_file()
    assert [e["path"] for e in data["logs"]] == [str(p) for p in outs]  # oldest first
    first = data["logs"][0]
    assert (first["trial"], first["operator"], first["note"]) == ("T-7", "Dr Ng", "left lobe")
    assert first["status"] == "ok" and first["missing"] is False
    assert first["frames"] == 300 and first["duration_s"] == pytest.approx(0.3)
    assert first["intact"] is True and first["complete"] is True and first["lost_frames"] == 0
    assert first["device"]["rows"] == 16 and first["source"] == "palpate simulate liver-with-tumour"
    assert first["calibration"]["created"] and len(first["calibration"]["sha256"]) == 64
    assert [e["path"] for e in listed("--trial", "T-8", env=env)["logs"]] == [str(outs[2])]
    monkeypatch.setenv("XDG_DATA_HOME", str(xdg))
    assert listed_here(capsys, "--search", "LEFT LOBE")["logs"][0]["path"] == str(outs[0])
    assert listed_here(capsys, "--search", "50%")["logs"] == []  # LIKE wildcards are text
    assert listed_here(capsys, "--since", "2999-01-01")["logs"] == []
    assert len(listed_here(capsys, "--since", "2000-01-01T00:00")["logs"]) == 3
    started = listed_here(capsys)["logs"][1]["started_utc"]  # the second log's start, with offset
    assert [e["path"] for e in listed_here(capsys, "--since", started)["logs"]] == [
        str(outs[1]), str(outs[2])]
    # the metadata is in the log itself, the data of record: a fresh library finds it again
    other = {"PALPATE_LIBRARY": str(tmp_path / "other.sqlite")}
    assert palpate("library", "add", str(tmp_path), env=other).returncode == 0
    again = listed(env=other)["logs"]
    assert [(e["trial"], e["note"]) for e in again] == [("T-7", "left lobe"), ("", ""), ("T-8", "")]


def test_moved_and_deleted_logs_are_missing_never_dropped(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_log(a, synthetic_block(300))
    write_log(b, synthetic_block(300, seed=1))
    assert palpate("library", "add", str(a), "--trial", "X").returncode == 0
    assert palpate("library", "add", str(b)).returncode == 0
    b.unlink()
    moved = tmp_path / "elsewhere" / "a-moved.mcap"
    moved.parent.mkdir()
    a.rename(moved)
    logs = listed()["logs"]
    assert [(e["path"], e["status"], e["missing"]) for e in logs] == [
        (str(a), "missing", True), (str(b), "missing", True)]
    proc = palpate("library", "list")
    assert "missing" in proc.stdout and "2 missing" in proc.stdout
    # adding the moved file takes over its entry (same id, trial kept); the deleted one stays missing
    proc = palpate("library", "add", str(moved), "--json")
    assert proc.returncode == 0, proc.stderr
    action = json.loads(proc.stdout)["logs"][0]
    assert action["action"] == "moved" and action["id"] == logs[0]["id"]
    after = listed()["logs"]
    assert [(e["path"], e["status"], e["trial"]) for e in after] == [
        (str(moved), "ok", "X"), (str(b), "missing", "")]


def test_library_add_refreshes_and_reports_what_is_not_a_log(tmp_path):
    log = tmp_path / "g.mcap"
    write_log(log, synthetic_block(500, gap_at=200, gap_frames=30))
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a log")
    proc = palpate("library", "add", str(log), str(junk), str(tmp_path / "none.mcap"))
    assert proc.returncode == 2
    errors = proc.stderr.strip().splitlines()
    assert len(errors) == 2 and "junk.mcap" in errors[0] and "none.mcap" in errors[1]
    assert "Traceback" not in proc.stderr and "1 added" in proc.stdout
    (entry,) = listed()["logs"]
    assert entry["lost_frames"] == 30 and entry["intact"] is False and entry["complete"] is True
    proc = palpate("library", "add", str(log), "--trial", "late", "--json")
    assert json.loads(proc.stdout)["logs"][0]["action"] == "updated"
    (entry,) = listed()["logs"]
    assert entry["trial"] == "late"
    with open(log, "ab") as f:  # the file changed since it was indexed
        f.write(b"\0")
    assert listed()["logs"][0]["status"] == "changed"


def test_markers_and_recorded_alerts_are_indexed(tmp_path):
    from devices.log import LogWriter

    block = synthetic_block(300)
    log = tmp_path / "ev.mcap"
    with LogWriter(log, block.info, source="test") as w:
        w.write_block(block)
        w.write_event("marker", "probe on the nodule")
        w.write_event("alert", "overforce 13 N", alert="overforce", active=True)
        w.write_event("alert", "overforce cleared", alert="overforce", active=False)
        w.write_event("alert", "sensor lost", alert="sensor_lost", active=True)
        w.write_event("alert", "stiff spot", alert="stiff_spot", state="raised")  # named states
        w.write_event("alert", "stiff spot cleared", alert="stiff_spot", state="cleared")
    assert palpate("library", "add", str(log)).returncode == 0
    (entry,) = listed()["logs"]
    assert [m["text"] for m in entry["markers"]] == ["probe on the nodule"]
    assert entry["alerts"] == {"overforce": 1, "sensor_lost": 1, "stiff_spot": 1}
    assert listed("--search", "nodule")["logs"][0]["path"] == str(log)


@pytest.mark.parametrize("breakage", ["corrupt", "locked", "not-a-directory", "newer-schema"])
def test_a_broken_library_costs_one_warning_line_never_the_recording(tmp_path, breakage):
    lib = tmp_path / "lib.sqlite"
    holder = None
    if breakage == "corrupt":
        lib.write_bytes(b"this is not an SQLite database at all" * 100)
    elif breakage == "locked":
        holder = sqlite3.connect(lib, isolation_level=None)
        holder.execute("CREATE TABLE t (x)")
        holder.execute("BEGIN EXCLUSIVE")  # another process holds the library
    elif breakage == "not-a-directory":
        (tmp_path / "plain-file").write_text("x")
        lib = tmp_path / "plain-file" / "lib.sqlite"
    else:
        with sqlite3.connect(lib) as c:
            c.execute("PRAGMA user_version = 99")
    env = {"PALPATE_LIBRARY": str(lib)}
    out = tmp_path / "kept.mcap"
    try:
        proc = simulate(out, "--trial", "T", env=env)
    finally:
        if holder is not None:
            holder.close()
    warning = proc.stderr.strip().splitlines()
    assert len(warning) == 1 and "warning" in warning[0] and str(lib) in warning[0], proc.stderr
    assert "library add" in warning[0] and "Traceback" not in proc.stderr
    info = json.loads(palpate("info", str(out), "--json").stdout)
    assert info["complete"] and info["frames"] == 300
    if breakage != "locked":  # the library's own commands say what is wrong, exit 2
        commands = [("library", "add", str(out))]
        if breakage != "not-a-directory":  # (there, reading finds no library: an empty one)
            commands.append(("library", "list"))
        for args in commands:
            proc = palpate(*args, env=env)
            assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
            assert str(lib) in proc.stderr and "Traceback" not in proc.stderr


def test_record_adds_its_log_with_metadata(tmp_path):
    link = tmp_path / "sensor"
    out = tmp_path / "rec.mcap"
    with Emulator(str(link)) as emu:
        emu.start()
        proc = palpate("record", "--port", str(link), "--out", str(out), "--duration", "0.5",
                       "--trial", "bench", "--operator", "ann", "--note", "emulator")
    assert proc.returncode == 0, proc.stderr
    (entry,) = listed()["logs"]
    assert entry["path"] == str(out) and entry["source"] == f"serial:{link}"
    assert (entry["trial"], entry["operator"], entry["note"]) == ("bench", "ann", "emulator")
    assert entry["frames"] >= 250 and entry["device"]["device_id"] == "palpate-emulator"


def test_schema_migrations_are_versioned_and_applied_once(tmp_path, monkeypatch):
    from app.library import schema, store
    from app.library.entry import read_log_entry

    path = tmp_path / "lib.sqlite"
    log = tmp_path / "m.mcap"
    write_log(log, synthetic_block(100))
    with store.Library(path) as lib:
        lib.add_log(read_log_entry(log), trial="kept")
    with sqlite3.connect(path) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == schema.SCHEMA_VERSION
    # a later Palpate adds a migration: opening brings the file up to date and keeps its rows
    extra = "ALTER TABLE logs ADD COLUMN site TEXT NOT NULL DEFAULT 'unknown';"
    monkeypatch.setattr(store, "MIGRATIONS", (*schema.MIGRATIONS, extra))
    monkeypatch.setattr(store, "SCHEMA_VERSION", schema.SCHEMA_VERSION + 1)
    with store.Library(path) as lib:
        (entry,) = lib.logs()
        assert entry["trial"] == "kept"
    with store.Library(path) as lib:  # applied once: a second open does not add the column again
        pass
    with sqlite3.connect(path) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == schema.SCHEMA_VERSION + 1
        assert c.execute("SELECT site FROM logs").fetchall() == [("unknown",)]
    monkeypatch.undo()
    with pytest.raises(store.LibraryError, match="newer than this Palpate"):
        store.Library(path)


def test_reading_never_creates_the_library_and_errors_are_one_line(tmp_path):
    env = {"PALPATE_LIBRARY": str(tmp_path / "absent" / "lib.sqlite")}
    proc = palpate("library", "list", env=env)
    assert proc.returncode == 0 and "no logs" in proc.stdout
    assert not (tmp_path / "absent").exists()
    assert json.loads(palpate("library", "trainees", "--json", env=env).stdout)["trainees"] == []
    for args, needle in [(["library", "list", "--since", "last week"], "--since"),
                         (["library", "scores", "--trainee", "nobody"], "nobody"),
                         (["library", "add", str(tmp_path / "empty-dir")], "no *.mcap")]:
        (tmp_path / "empty-dir").mkdir(exist_ok=True)
        proc = palpate(*args, env=env)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_a_library_of_an_older_palpate_is_brought_up_to_date_by_a_reader(tmp_path):
    """Version 1 (before each sensor's history) read by `library list`: upgraded once, its rows kept."""
    from app.library import schema, store
    from app.library.entry import read_log_entry

    path = tmp_path / "old.sqlite"
    log = tmp_path / "m.mcap"
    write_log(log, synthetic_block(100))
    with store.Library(path) as lib:
        lib.add_log(read_log_entry(log), trial="old")
    with sqlite3.connect(path) as c:  # as version 1 left it
        c.execute("ALTER TABLE logs DROP COLUMN calibration_detail")
        c.execute("ALTER TABLE logs DROP COLUMN health")
        c.execute("PRAGMA user_version = 1")
    with store.Library(path, writable=False) as lib:
        (entry,) = lib.logs()
    assert entry["trial"] == "old" and entry["health"] == {} and entry["calibration_detail"] == {}
    with sqlite3.connect(path) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == schema.SCHEMA_VERSION
    with store.Library(path) as lib:  # added again: the new facts fill in
        lib.add_log(read_log_entry(log))
        (entry,) = lib.logs()
    assert entry["trial"] == "old"
