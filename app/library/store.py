"""The library: one SQLite file indexing logs and keeping trainees' scores.

The file is ``PALPATE_LIBRARY`` if set, else ``library.sqlite`` in the user's
data directory (platformdirs, so ``XDG_DATA_HOME`` is honoured on Linux). Every
failure to open, read or write it (locked past the timeout, corrupt, read-only,
made by a newer Palpate) is a ``LibraryError`` with one line naming the file.
Reading never creates the file; a missing library is an empty one.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.library.entry import LogEntry
from app.library.schema import MIGRATIONS, SCHEMA_VERSION
from devices.errors import InvalidValueError, PalpateError

LIBRARY_ENV = "PALPATE_LIBRARY"
LIBRARY_FILE = "library.sqlite"
TRAINEE_NAME_MAX = 200


class LibraryError(PalpateError, OSError):
    """The library file cannot be opened, read or written (one line naming it)."""


class _Outdated(LibraryError):
    """A library an older Palpate made, opened read-only: it needs its migrations first."""


def library_path() -> Path:
    """Where the library is: ``$PALPATE_LIBRARY``, else the user's data directory."""
    env = os.environ.get(LIBRARY_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_data_dir("palpate", appauthor=False)) / LIBRARY_FILE


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def trainee_name(text: str) -> str:
    """A trainee's name as stored: inner whitespace collapsed; empty or absurdly long refused."""
    name = " ".join(str(text).split())
    if not name:
        raise InvalidValueError("trainee name is empty; give the trainee's name")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in name):
        raise InvalidValueError(f"trainee name {name[:40]!r} holds a control character (a NUL or "
                                "the like); give the name as it is written")
    if len(name) > TRAINEE_NAME_MAX:
        raise InvalidValueError(f"trainee name is longer than {TRAINEE_NAME_MAX} characters")
    return name


class Library:
    """An open library. ``writable=False`` opens read-only and never creates the file."""

    def __init__(self, path: str | os.PathLike[str] | None = None, *, writable: bool = True,
                 timeout_s: float = 5.0) -> None:
        self.path = Path(path) if path is not None else library_path()
        self._conn: sqlite3.Connection | None = None
        if not writable and not self.path.exists():
            return  # an empty library: nothing to read, nothing created
        with self._errors("cannot be opened"):
            if writable:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self._connect(writable, timeout_s)
            except _Outdated:
                # an older Palpate's library: brought up to date once (its migrations only add), then read
                self.close()
                try:
                    self._connect(True, timeout_s, create=False)
                except (sqlite3.Error, OSError):
                    raise LibraryError(f"library {self.path}: made by an older Palpate and cannot be brought up "
                                       "to date (no write access); open it once with write access") from None
                self.close()
                self._connect(False, timeout_s)
            except sqlite3.OperationalError as exc:
                if writable or "readonly" not in str(exc):
                    raise
                # a writer stopped mid-transaction (killed, a full disk) left its journal: only a
                # connection that may write rolls it back; then the library reads as it was
                self.close()
                self._connect(True, timeout_s, create=False)
                self.close()
                self._connect(False, timeout_s)

    def _connect(self, writable: bool, timeout_s: float, create: bool = True) -> None:
        mode = ("rwc" if create else "rw") if writable else "ro"
        self._conn = sqlite3.connect(f"file:{_quote(self.path)}?mode={mode}", uri=True, timeout=timeout_s,
                                     isolation_level=None)
        self._conn.row_factory = sqlite3.Row
        self._conn.execute("PRAGMA foreign_keys = ON")
        self._migrate(writable)

    # -- plumbing
    @contextmanager
    def _errors(self, doing: str) -> Iterator[None]:
        try:
            yield
        except sqlite3.Error as exc:
            raise LibraryError(f"library {self.path}: {doing} ({exc}); set {LIBRARY_ENV} to use "
                               "another file") from None
        except OSError as exc:
            if isinstance(exc, LibraryError):
                raise
            raise LibraryError(f"library {self.path}: {doing} ({exc.strerror or exc})") from None

    @contextmanager
    def _write(self, doing: str) -> Iterator[sqlite3.Connection]:
        with self._errors(doing):
            if self._conn is None:
                raise LibraryError(f"library {self.path}: opened read-only")
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def _migrate(self, writable: bool) -> None:
        conn = self._conn
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise LibraryError(f"library {self.path}: schema version {version} is newer than this "
                               f"Palpate's ({SCHEMA_VERSION}); use a newer Palpate")
        if version == SCHEMA_VERSION:
            return
        if not writable:
            raise _Outdated(f"library {self.path}: schema version {version} needs upgrading to "
                            f"{SCHEMA_VERSION}, which needs write access")
        conn.execute("BEGIN IMMEDIATE")
        try:
            version = conn.execute("PRAGMA user_version").fetchone()[0]  # another process may have
            for number in range(version, SCHEMA_VERSION):
                for statement in _statements(MIGRATIONS[number]):
                    conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {number + 1}")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _rows(self, sql: str, args=()) -> list[sqlite3.Row]:
        if self._conn is None:
            return []
        with self._errors("cannot be read"):
            return self._conn.execute(sql, args).fetchall()

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> Library:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- logs
    def add_log(self, entry: LogEntry, trial: str | None = None, operator: str | None = None,
                note: str | None = None) -> tuple[int, str]:
        """Index a log; returns (id, "added" | "updated" | "moved").

        The same path again refreshes its entry. A log whose identity (start
        time, device, source) matches an entry whose file is gone is that
        entry moved: its path is updated. ``trial``/``operator``/``note``
        given here win over what the library had, which wins over the log's own.
        """
        given = {"trial": trial, "operator": operator, "note": note}
        now = utc_now()
        with self._write("cannot be written") as conn:
            row = conn.execute("SELECT * FROM logs WHERE path = ?", (entry.path,)).fetchone()
            action = "updated"
            # another log now at that path (a new start time): its entry starts afresh
            replaced = row is not None and row["start_unix_ns"] != entry.start_unix_ns
            inherit = row is not None and not replaced
            if row is None and entry.start_unix_ns is not None:
                for cand in conn.execute(
                        "SELECT * FROM logs WHERE start_unix_ns = ? AND device_id = ? AND source = ?",
                        (entry.start_unix_ns, entry.device_id, entry.source)):
                    if not os.path.exists(cand["path"]):
                        row, action, inherit = cand, "moved", True
                        break
            meta = {k: (given[k] if given[k] is not None else
                        (row[k] if inherit and row[k] else entry.metadata.get(k, "")))
                    for k in given}
            facts = {
                "path": entry.path, "indexed_utc": now, "started_utc": entry.started_utc,
                "start_unix_ns": entry.start_unix_ns, "duration_s": entry.duration_s,
                "frames": entry.frames, "device_id": entry.device_id, "rows": entry.rows,
                "cols": entry.cols, "sample_rate_hz": entry.sample_rate_hz,
                "calibration_sha256": entry.calibration_sha256,
                "calibration_created": entry.calibration_created, "source": entry.source,
                "complete": int(entry.complete), "intact": int(entry.intact),
                "lost_frames": entry.lost_frames, "size_bytes": entry.size_bytes,
                "mtime_ns": entry.mtime_ns,
                "calibration_detail": json.dumps(entry.calibration_detail, allow_nan=False),
                "health": json.dumps(entry.health, allow_nan=False), **meta}
            if row is None or replaced:
                facts["added_utc"] = now
            if row is None:
                cols = ", ".join(facts)
                marks = ", ".join("?" * len(facts))
                log_id = conn.execute(f"INSERT INTO logs ({cols}) VALUES ({marks})",
                                      tuple(facts.values())).lastrowid
                action = "added"
            else:
                log_id = row["id"]
                sets = ", ".join(f"{k} = ?" for k in facts)
                conn.execute(f"UPDATE logs SET {sets} WHERE id = ?", (*facts.values(), log_id))
                conn.execute("DELETE FROM log_events WHERE log_id = ?", (log_id,))
            conn.executemany(
                "INSERT INTO log_events (log_id, kind, time_s, text, alert, active) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                [(log_id, e.kind, e.time_s, e.text, e.alert,
                  None if e.active is None else int(e.active)) for e in entry.events])
        return int(log_id), action

    def logs(self, trial: str | None = None, since_unix_ns: int | None = None,
             text: str | None = None) -> list[dict[str, Any]]:
        """Indexed logs, oldest first, each with ``status`` ok / missing / changed (see ``describe_log``).

        ``text`` keeps the logs whose path, trial, operator, note, source,
        device or markers contain it (case-insensitive).
        """
        where, args = [], {}
        if trial is not None:
            where.append("trial = :trial")
            args["trial"] = trial
        if since_unix_ns is not None:
            where.append("start_unix_ns >= :since")
            args["since"] = min(max(int(since_unix_ns), -2**63), 2**63 - 1)  # SQLite's int64
        if text:
            args["text"] = f"%{_like_escape(text)}%"
            fields = ("path", "trial", "operator", "note", "source", "device_id")
            like = " OR ".join(f"{f} LIKE :text ESCAPE '\\'" for f in fields)
            where.append(f"({like} OR id IN (SELECT log_id FROM log_events WHERE kind = 'marker' "
                         "AND text LIKE :text ESCAPE '\\'))")
        sql = "SELECT * FROM logs" + (" WHERE " + " AND ".join(where) if where else "")
        rows = self._rows(sql + " ORDER BY start_unix_ns, id", args)
        events = self._events_by_log()
        return [describe_log(r, events.get(r["id"], [])) for r in rows]

    def _events_by_log(self) -> dict[int, list[sqlite3.Row]]:
        out: dict[int, list[sqlite3.Row]] = {}
        for e in self._rows("SELECT * FROM log_events ORDER BY log_id, time_s"):
            out.setdefault(e["log_id"], []).append(e)
        return out

    # -- trainees and scores
    def add_score(self, trainee: str, score: dict[str, Any], via: str) -> int:
        """Store one training score (``sim.scenarios.Score.as_dict()``) for a trainee."""
        name = trainee_name(trainee)
        now = utc_now()
        with self._write("cannot be written") as conn:
            row = conn.execute("SELECT id FROM trainees WHERE name = ?", (name,)).fetchone()
            tid = row["id"] if row else conn.execute(
                "INSERT INTO trainees (name, added_utc) VALUES (?, ?)", (name, now)).lastrowid
            sid = conn.execute(
                "INSERT INTO scores (trainee_id, scored_utc, scenario, hits, misses, false_marks, "
                "localisation_error_mm, time_taken_s, grasps, via, detail) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (tid, now, str(score["scenario"]), int(score["hits"]), int(score["misses"]),
                 int(score["false_marks"]), score.get("localisation_error_mm"),
                 float(score["time_taken_s"]), int(score.get("grasps", 0)), via,
                 json.dumps(score, allow_nan=False))).lastrowid
        return int(sid)

    def trainees(self) -> list[dict[str, Any]]:
        rows = self._rows(
            "SELECT t.name, COUNT(s.id) AS sessions, MIN(s.scored_utc) AS first_utc, "
            "MAX(s.scored_utc) AS last_utc, SUM(s.hits) AS hits, SUM(s.misses) AS misses, "
            "SUM(s.false_marks) AS false_marks FROM trainees t LEFT JOIN scores s "
            "ON s.trainee_id = t.id GROUP BY t.id ORDER BY t.name COLLATE NOCASE")
        return [{"name": r["name"], "sessions": r["sessions"], "first_utc": r["first_utc"],
                 "last_utc": r["last_utc"], "hits": r["hits"] or 0, "misses": r["misses"] or 0,
                 "false_marks": r["false_marks"] or 0} for r in rows]

    def scores(self, trainee: str) -> list[dict[str, Any]] | None:
        """A trainee's scores, oldest first; None if there is no such trainee."""
        name = trainee_name(trainee)
        if not self._rows("SELECT id FROM trainees WHERE name = ?", (name,)):
            return None
        rows = self._rows(
            "SELECT s.* FROM scores s JOIN trainees t ON s.trainee_id = t.id WHERE t.name = ? "
            "ORDER BY s.scored_utc, s.id", (name,))
        return [{"scored_utc": r["scored_utc"], "scenario": r["scenario"], "hits": r["hits"],
                 "misses": r["misses"], "false_marks": r["false_marks"],
                 "localisation_error_mm": r["localisation_error_mm"],
                 "time_taken_s": r["time_taken_s"], "grasps": r["grasps"], "via": r["via"]}
                for r in rows]


def describe_log(row: sqlite3.Row, events: list[sqlite3.Row]) -> dict[str, Any]:
    """One indexed log as ``library list --json`` prints it.

    ``status``: ``ok``; ``missing`` when the file is no longer at its path (moved
    or deleted: the entry stays); ``changed`` when its size or time differs from
    when it was indexed (``library add`` it again).
    """
    try:
        st = os.stat(row["path"])
    except OSError:
        status = "missing"
    else:
        status = "ok" if (st.st_size, st.st_mtime_ns) == (row["size_bytes"], row["mtime_ns"]) \
            else "changed"
    alerts: dict[str, int] = {}
    for e in events:
        if e["kind"] == "alert" and e["active"]:
            alerts[e["alert"]] = alerts.get(e["alert"], 0) + 1
    return {
        "id": row["id"], "path": row["path"], "status": status, "missing": status == "missing",
        "started_utc": row["started_utc"], "duration_s": row["duration_s"], "frames": row["frames"],
        "device": {"device_id": row["device_id"], "rows": row["rows"], "cols": row["cols"],
                   "sample_rate_hz": row["sample_rate_hz"]},
        "calibration": None if row["calibration_sha256"] is None else {
            "sha256": row["calibration_sha256"], "created": row["calibration_created"]},
        "source": row["source"], "complete": bool(row["complete"]), "intact": bool(row["intact"]),
        "lost_frames": row["lost_frames"],
        "markers": [{"time_s": e["time_s"], "text": e["text"]} for e in events if e["kind"] == "marker"],
        "alerts": alerts,
        "trial": row["trial"], "operator": row["operator"], "note": row["note"],
        "added_utc": row["added_utc"], "indexed_utc": row["indexed_utc"],
        "calibration_detail": json.loads(row["calibration_detail"]), "health": json.loads(row["health"]),
        "sensor_events": [{"kind": e["kind"], "time_s": e["time_s"], "text": e["text"]} for e in events
                          if e["kind"] in ("calibration", "recalibrate")],
    }


def _statements(script: str) -> Iterator[str]:
    """The SQL statements of a migration script, one by one (executescript would commit)."""
    buf = ""
    for line in script.splitlines(keepends=True):
        buf += line
        if sqlite3.complete_statement(buf):
            if buf.strip():
                yield buf.strip()
            buf = ""
    if buf.strip():
        raise ValueError(f"migration ends inside a statement: {buf.strip()[:60]!r}")


def _quote(path: Path) -> str:
    from urllib.parse import quote

    return quote(str(path.absolute()))


def _like_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
