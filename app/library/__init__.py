"""The session library: an SQLite index of logs, and trainees' scores (Qt-free).

``store`` is the file and its queries, ``entry`` what is read from a log,
``schema`` the migrations. ``index_written_log`` is what a command that has
just written a log calls: the log is already safe on disk, so a library that
cannot be written costs one warning line, never the recording.
"""

from __future__ import annotations

import sys
from typing import TextIO

INDEX_TIMEOUT_S = 2.0  # how long a just-written log waits for a library another process holds


def index_written_log(path, *, prog: str, trial: str | None = None, operator: str | None = None,
                      note: str | None = None, stream: TextIO | None = None) -> str | None:
    """Add a log just written to the library; on failure print one warning line and return it.

    Never raises (apart from KeyboardInterrupt): the recording matters more than its index.
    """
    from app.library.entry import read_log_entry
    from app.library.store import Library

    try:
        entry = read_log_entry(path)
        with Library(timeout_s=INDEX_TIMEOUT_S) as lib:
            lib.add_log(entry, trial=trial, operator=operator, note=note)
        return None
    except Exception as exc:  # noqa: BLE001 - any failure of the index is only a warning
        text = " ".join((str(exc) or type(exc).__name__).split())
        line = (f"{prog}: warning: not added to the library: {text}; the log {path} is written: "
                "add it later with `palpate library add`")
        print(line, file=stream if stream is not None else sys.stderr, flush=True)
        return line
