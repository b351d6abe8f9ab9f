"""One policy for every file Palpate writes: checked before anything runs, written whole or not at all.

``check_output_path`` is called by each command on its output option before it
does any work: the parent directory must exist (it is never created), the
target must not be a directory or anything but a regular file, and, unless
``overwrite``, must not exist at all (a recording is evidence: Palpate never
writes over one). The error names the option and is an ``InvalidValueError``
(exit 2). ``atomic_output`` gives a temporary file beside the target to write,
and moves it into place only once complete; on any failure (an
exception, Ctrl-C, a full disk) the temporary file is removed, so nothing is
left behind. Logs that must survive a crash (``record``, ``simulate``) are
written in place instead, by ``devices.log.LogWriter``, which never replaces
an existing file.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from devices.errors import InvalidValueError

LOG_SUFFIX = ".mcap"  # every log Palpate writes is an MCAP file named so (Foxglove, mcap's tools)


def check_log_path(text: str | os.PathLike[str], flag: str = "--out") -> Path:
    """``check_output_path`` for a log: never written over, and named ``*.mcap``."""
    return check_output_path(text, flag, suffix=LOG_SUFFIX)


def check_output_path(text: str | os.PathLike[str], flag: str = "--out", *, overwrite: bool = False,
                      suffix: str | None = None) -> Path:
    """The checked path of an output option (see the module docstring)."""
    shown = os.fspath(text)
    if not shown:
        raise InvalidValueError(f"{flag}: empty path; name a file to write")
    path = Path(shown)
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise InvalidValueError(f"{flag} {shown}: cannot be checked ({exc.strerror})") from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InvalidValueError(f"{flag} {shown}: is a directory; name a file in it")
    parent = path.parent
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise InvalidValueError(f"{flag} {shown}: directory {parent} {what}")
    if suffix is not None and path.suffix.lower() != suffix:
        raise InvalidValueError(f"{flag} {shown}: the file name must end in {suffix}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InvalidValueError(f"{flag} {shown}: directory {parent} is not writable")
    if st is not None or os.path.islink(path):
        if not overwrite:
            raise InvalidValueError(f"{flag} {shown}: already exists; Palpate does not write over a "
                                    "file: choose another name or remove it")
        if st is None or not stat.S_ISREG(st.st_mode):
            raise InvalidValueError(f"{flag} {shown}: exists and is not a regular file")
    return path


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; moved to ``path`` only when the block completes.

    The temporary file keeps ``path``'s suffix (so tools that pick a format by
    the name, as Qt does, still do). Without ``overwrite`` an existing ``path``,
    even one that appeared meanwhile, is never replaced (FileExistsError).
    """
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}",
                                dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        if overwrite:
            os.replace(tmp, path)
        else:
            _move_new(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _move_new(tmp: Path, path: Path) -> None:
    """Move ``tmp`` to ``path`` unless ``path`` exists (a hard link is atomic about that)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise
    except OSError:  # a file system without hard links
        if os.path.lexists(path):
            raise FileExistsError(f"{path}: already exists") from None
        os.rename(tmp, path)
        return
    tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
