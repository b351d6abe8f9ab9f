"""The library's SQLite schema, as numbered migrations.

``PRAGMA user_version`` holds the number of migrations applied. Opening a
library applies the missing ones in order, each in its own transaction, so a
library made by an older Palpate is brought up to date and one made by a newer
Palpate is refused instead of being written in a shape it does not expect.
Never edit a migration that has shipped: append a new one.
"""

from __future__ import annotations

MIGRATIONS: tuple[str, ...] = (
    # 1: logs with what they hold, their markers and alerts; trainees and their scores
    """
    CREATE TABLE logs (
        id INTEGER PRIMARY KEY,
        path TEXT NOT NULL UNIQUE,          -- absolute
        added_utc TEXT NOT NULL,
        indexed_utc TEXT NOT NULL,
        started_utc TEXT NOT NULL,
        start_unix_ns INTEGER,
        duration_s REAL NOT NULL,
        frames INTEGER NOT NULL,
        device_id TEXT NOT NULL,
        rows INTEGER NOT NULL,
        cols INTEGER NOT NULL,
        sample_rate_hz REAL NOT NULL,
        calibration_sha256 TEXT,            -- of the embedded calibration file; NULL if none
        calibration_created TEXT,
        source TEXT NOT NULL,
        complete INTEGER NOT NULL,          -- closed cleanly (not read in recovery mode)
        intact INTEGER NOT NULL,            -- complete and nothing lost or damaged
        lost_frames INTEGER NOT NULL,
        size_bytes INTEGER NOT NULL,
        mtime_ns INTEGER NOT NULL,
        trial TEXT NOT NULL DEFAULT '',
        operator TEXT NOT NULL DEFAULT '',
        note TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX logs_by_start ON logs(start_unix_ns);
    CREATE INDEX logs_by_trial ON logs(trial);
    CREATE TABLE log_events (
        log_id INTEGER NOT NULL REFERENCES logs(id) ON DELETE CASCADE,
        kind TEXT NOT NULL,                 -- 'marker' or 'alert'
        time_s REAL,
        text TEXT NOT NULL,
        alert TEXT,                         -- an alert's kind (overforce, ...)
        active INTEGER                      -- an alert edge: 1 raised, 0 cleared
    );
    CREATE INDEX log_events_by_log ON log_events(log_id);
    CREATE TABLE trainees (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE COLLATE NOCASE,
        added_utc TEXT NOT NULL
    );
    CREATE TABLE scores (
        id INTEGER PRIMARY KEY,
        trainee_id INTEGER NOT NULL REFERENCES trainees(id),
        scored_utc TEXT NOT NULL,
        scenario TEXT NOT NULL,
        hits INTEGER NOT NULL,
        misses INTEGER NOT NULL,
        false_marks INTEGER NOT NULL,
        localisation_error_mm REAL,         -- NULL without hits
        time_taken_s REAL NOT NULL,
        grasps INTEGER NOT NULL,
        via TEXT NOT NULL,                  -- 'window' or 'train'
        detail TEXT NOT NULL                -- the whole score as JSON
    );
    CREATE INDEX scores_by_trainee ON scores(trainee_id, scored_utc);
    """,
    # 2: each sensor's history: what the embedded calibration says of itself (file, date, device, fit
    # error, equilibration) and the log's closing health record (drift per film, tares, masked taxels)
    """
    ALTER TABLE logs ADD COLUMN calibration_detail TEXT NOT NULL DEFAULT '{}';
    ALTER TABLE logs ADD COLUMN health TEXT NOT NULL DEFAULT '{}';
    """,
)

SCHEMA_VERSION = len(MIGRATIONS)
