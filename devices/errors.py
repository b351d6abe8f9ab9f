"""Palpate's small exception hierarchy.

Every error a user can cause derives from a builtin (``ValueError``,
``ConnectionError``, ``OSError``) and carries a one-line message that names the
thing at fault (an argument, a key, a file, a port). The command line prints
``str(error)`` on one line and exits 2.
"""


class PalpateError(Exception):
    """Base of every error Palpate raises on purpose."""


class InvalidValueError(PalpateError, ValueError):
    """An argument or a value read from a file is out of range or malformed."""


class FileFormatError(PalpateError, ValueError):
    """A file (calibration, device, phantom, recording) cannot be read as what it claims to be."""


class DeviceError(PalpateError, ConnectionError):
    """A port cannot be opened, vanished, or speaks something other than protocol v1."""
