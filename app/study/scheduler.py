"""``study --scheduler ADDRESS``: is it a Dask scheduler that answers? Asked before Dask is.

Dask's client waits for the scheduler's handshake without a deadline, and trusts the
length the first 8 bytes announce: a port that accepts and says nothing hung the study
(killed after 40 s), one that sent something else made it allocate 3.07 EiB and end in
a traceback. ``check_scheduler`` connects itself, with a deadline, and reads the
handshake a Dask scheduler sends on every new connection (its first message: a
length-prefixed msgpack map with ``compression`` and ``pickle-protocol``; it gets its
own greeting back, so the handshake completes), refusing anything else with one line
naming the address. Only then does the study hand the address to Dask.
"""

from __future__ import annotations

import socket
import struct
import time
from urllib.parse import urlsplit

from devices.errors import DeviceError

CHECK_TIMEOUT_S = 5.0  # the whole check: connect and handshake (one line within 10 s of asking)
MAX_HANDSHAKE_BYTES = 1 << 16  # a scheduler's handshake is a few hundred bytes
HANDSHAKE_KEYS = (b"compression", b"pickle-protocol")


def scheduler_address(text: str) -> tuple[str, int]:
    """(host, port) of ``tcp://HOST:PORT`` or ``HOST:PORT``; one line for anything else."""
    url = urlsplit(text if "://" in text else f"tcp://{text}")
    if url.scheme != "tcp":
        raise DeviceError(f"--scheduler {text}: only tcp://HOST:PORT schedulers are supported")
    try:
        port = url.port
    except ValueError:
        port = None
    if not url.hostname or port is None or url.path not in ("", "/"):
        raise DeviceError(f"--scheduler {text}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")
    return url.hostname, port


def check_scheduler(text: str, timeout_s: float = CHECK_TIMEOUT_S) -> str:
    """The address as Dask takes it, once a Dask scheduler answered there within ``timeout_s``."""
    host, port = scheduler_address(text)
    try:
        head, body = _greeting(host, port, timeout_s)
    except TimeoutError:
        raise DeviceError(f"--scheduler {text}: no answer within {timeout_s:g} s (a Dask scheduler "
                          "greets every connection at once; is it one?)") from None
    except OSError as exc:
        raise DeviceError(f"--scheduler {text}: cannot connect ({exc.strerror or exc}); is a Dask "
                          "scheduler running there?") from None
    if body is None:
        raise DeviceError(f"--scheduler {text}: not a Dask scheduler (it sent {head.hex()} where a "
                          "scheduler's handshake begins)")
    if not all(key in body for key in HANDSHAKE_KEYS):
        raise DeviceError(f"--scheduler {text}: not a Dask scheduler (its first message is not "
                          "Dask's handshake)")
    return f"tcp://{host}:{port}"


def _greeting(host: str, port: int, timeout_s: float) -> tuple[bytes, bytes | None]:
    """The first message of the peer: its 8-byte length and its body (None when the length is not
    one a handshake has: nothing more is read). A Dask scheduler gets its own greeting back, so
    the handshake completes quietly on its side."""
    deadline = time.monotonic() + timeout_s
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        head = _read(sock, 8, deadline)
        (length,) = struct.unpack("<Q", head)
        if not 0 < length <= MAX_HANDSHAKE_BYTES:
            return head, None
        body = _read(sock, length, deadline)
        if all(key in body for key in HANDSHAKE_KEYS):
            sock.sendall(head + body)
        return head, body


def _read(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Exactly ``n`` bytes before ``deadline``; TimeoutError if they do not come, ConnectionError
    if the peer closes first."""
    parts, got = [], 0
    while got < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(n - got)
        if not chunk:
            raise ConnectionResetError(0, "it closed the connection without a word")
        parts.append(chunk)
        got += len(chunk)
    return b"".join(parts)
