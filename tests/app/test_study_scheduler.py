"""``palpate study --scheduler`` pointed at things that are not a Dask scheduler: one line, soon.

On main a port that accepted and said nothing hung the study (killed after 40 s), and one that
sent something else ended in a traceback allocating 3.07 EiB. Each case here is a real socket on
127.0.0.1 in this process: a listener that accepts and stays silent, one that answers like a web
server, one that sends 8 bytes announcing an absurd length, and a closed port. (A real scheduler
is ``test_study.py``'s.)
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from app.study.scheduler import check_scheduler, scheduler_address
from devices.errors import DeviceError

ROOT = Path(__file__).resolve().parents[2]


class Listener:
    """A TCP server on 127.0.0.1 that accepts every connection and answers it with ``reply``
    (nothing: it stays silent), on its own thread."""

    def __init__(self, reply: bytes = b"") -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.reply = reply
        self.accepted: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.accepted.append(conn)  # kept open: a peer that never answers
            if self.reply:
                conn.sendall(self.reply)

    def close(self) -> None:
        self.sock.close()
        for c in self.accepted:
            c.close()


@pytest.fixture
def log(tmp_path):
    out = tmp_path / "one.mcap"
    proc = subprocess.run([sys.executable, "-m", "app", "simulate", "--tissue", "liver-with-tumour",
                           "--position-mm", "17", "12", "--duration", "0.5", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


def closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("peer, needle", [
    ("silent", "no answer within"),
    ("http", "not a Dask scheduler"),
    ("absurd-length", "not a Dask scheduler"),
    ("closed", "cannot connect"),
])
def test_study_refuses_with_one_line(log, peer, needle):
    listener = None
    if peer == "closed":
        port = closed_port()
    else:
        reply = {"silent": b"", "http": b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n",
                 "absurd-length": b"\xff" * 8 + b"garbage"}[peer]
        listener = Listener(reply)
        port = listener.port
    address = f"tcp://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "app", "study", str(log), "--scheduler", address],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        if listener is not None:
            listener.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert address in lines[0] and needle in lines[0], lines[0]
    print(f"{peer}: {elapsed:.1f} s, {lines[0]}")  # the wall time is reported, never asserted


def test_the_check_itself_against_each_kind_of_peer():
    silent = Listener()
    try:
        with pytest.raises(DeviceError, match="no answer within 0.5 s"):
            check_scheduler(f"127.0.0.1:{silent.port}", timeout_s=0.5)
    finally:
        silent.close()
    with pytest.raises(DeviceError, match="cannot connect"):
        check_scheduler(f"tcp://127.0.0.1:{closed_port()}", timeout_s=2.0)
    for bad in ("ucx://127.0.0.1:8786", "tcp://127.0.0.1", "tcp://:8786", "tcp://127.0.0.1:x"):
        with pytest.raises(DeviceError, match="--scheduler"):
            scheduler_address(bad)
    assert scheduler_address("localhost:8786") == ("localhost", 8786)
