"""Palpate's small exception hierarchy.

Every error a user can cause derives from a builtin (``ValueError``,
``ConnectionError``, ``OSError``) and carries a one-line message that names the
thing at fault (an argument, a key, a file, a port). The command line prints
``str(error)`` on one line and exits 2.
"""

import math


class PalpateError(Exception):
    """Base of every error Palpate raises on purpose."""


class InvalidValueError(PalpateError, ValueError):
    """An argument or a value read from a file is out of range or malformed."""


class FileFormatError(PalpateError, ValueError):
    """A file (calibration, device, phantom, recording) cannot be read as what it claims to be."""


class FileValueError(FileFormatError, InvalidValueError):
    """A value in a file has the right type but lies outside what is allowed (a file's bad value)."""


class DeviceError(PalpateError, ConnectionError):
    """A port cannot be opened, vanished, or speaks something other than protocol v1."""


def positive(name: str, value: float, allow_zero: bool = False) -> float:
    """``value`` as a float if finite and positive (or zero with ``allow_zero``), else ``InvalidValueError``."""
    value = float(value)
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise InvalidValueError(f"{name} must be {'>= 0' if allow_zero else 'positive'} and finite, got {value!r}")
    return value
