"""Reading TOML files (calibration, classes, device, phantom, scenario).

Every way reading can fail (missing, a directory, unreadable, not UTF-8, not
TOML) raises one ``FileFormatError`` line that names the file, so the callers
only validate keys (with ``devices.toml_schema``). Files Palpate writes
are written with ``tomli_w``.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from devices.errors import FileFormatError

MAX_TOML_BYTES = 16 << 20  # far above any Palpate file; a bigger one is not one of ours


def read_toml(path: str | os.PathLike[str], what: str = "") -> dict:
    """Parse ``path`` as TOML; ``what`` (e.g. ``"device file"``) starts the error message."""
    p = Path(path)
    name = f"{what} {p}" if what else str(p)
    try:
        if p.is_dir():
            raise FileFormatError(f"{name}: is a directory, not a file")
        with open(p, "rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise FileFormatError(f"{name}: does not exist") from None
    except OSError as exc:
        raise FileFormatError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    if len(raw) > MAX_TOML_BYTES:
        raise FileFormatError(f"{name}: larger than {MAX_TOML_BYTES >> 20} MiB, not a Palpate TOML file")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise FileFormatError(f"{name}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{name}: not valid TOML ({exc})") from None


