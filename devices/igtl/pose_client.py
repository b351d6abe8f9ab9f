"""Tool poses from an OpenIGTLink server (PLUS, a tracker): TRANSFORM messages, stamped on arrival.

``IgtlPoseClient`` connects to HOST:PORT on its own thread, reads every message,
keeps the TRANSFORMs (optionally only those of one device name) as
``PoseSample``s stamped with ``time.monotonic()`` at arrival, the clock frames
carry, and hands them over through a bounded queue (the oldest dropped and
counted). A server that goes away is reconnected to once a second; bytes that are
not OpenIGTLink cost one log line and the connection. Blocking reads with a
timeout: the thread sleeps while nothing arrives, it never spins.
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from devices.igtl.framing import IgtlFormatError, MessageReader, read_transform

RECONNECT_S = 1.0
READ_TIMEOUT_S = 0.25
QUEUE_POSES = 65536
MAX_BODY_BYTES = 1 << 20
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoseSample:
    """One pose: ``matrix`` (4x4, mm) of ``name`` (the TRANSFORM's device name, e.g. ToolToReference),
    arrived at ``host_time_s`` (``time.monotonic()``); ``sender_time_s`` the sender's timestamp
    (s since 1970, NaN if it sent none)."""

    host_time_s: float
    name: str
    matrix: np.ndarray
    sender_time_s: float = math.nan


@dataclass
class PoseStats:
    poses: int = 0
    other_messages: int = 0  # not TRANSFORM, or another device name
    bad_messages: int = 0  # a TRANSFORM body of the wrong size or not finite, a CRC that fails
    dropped: int = 0  # beyond the queue
    reconnects: int = 0
    errors: list[str] = field(default_factory=list)


class IgtlPoseClient:
    """Reads TRANSFORMs from an OpenIGTLink server; ``read()`` returns what arrived since the last call."""

    def __init__(self, host: str, port: int, *, name: str | None = None, log=None) -> None:
        self.host, self.port, self.name = host, int(port), name
        self._log_line = log or _log.warning
        self._last_line = ""
        self.stats = PoseStats()
        self.connected = False
        self._queue: collections.deque[PoseSample] = collections.deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def log(self, line: str) -> None:
        """One line, not repeated while the same thing keeps happening (a server that keeps refusing)."""
        if line != self._last_line:
            self._last_line = line
            self._log_line(line)

    @property
    def label(self) -> str:
        return f"igtl:{self.host}:{self.port}" + (f"/{self.name}" if self.name else "")

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="palpate-igtl-pose", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    @property
    def io_thread(self) -> threading.Thread | None:
        return self._thread

    def read(self) -> list[PoseSample]:
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def _run(self) -> None:
        first = True
        while not self._stop.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=2.0)
            except OSError as exc:
                if first:
                    self.log(f"OpenIGTLink pose server {self.host}:{self.port}: {exc.strerror or exc}; "
                             f"trying again every {RECONNECT_S:g} s")
                first = False
                self._stop.wait(RECONNECT_S)
                continue
            if not first:
                self.stats.reconnects += 1
            first = False
            self.connected = True
            self._last_line = ""
            try:
                self._read_from(sock)
            finally:
                self.connected = False
                sock.close()
            self._stop.wait(RECONNECT_S)

    def _read_from(self, sock: socket.socket) -> None:
        sock.settimeout(READ_TIMEOUT_S)
        reader = MessageReader(max_body_bytes=MAX_BODY_BYTES)
        while not self._stop.is_set():
            try:
                data = sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            now = time.monotonic()
            try:
                messages = reader.feed(data)
            except IgtlFormatError as exc:
                self.stats.bad_messages += 1
                self.log(f"OpenIGTLink pose server {self.host}:{self.port} sent something that is not "
                         f"OpenIGTLink ({exc}): reconnecting")
                return
            self.stats.bad_messages += reader.crc_failures
            reader.crc_failures = 0
            for header, body in messages:
                if header.type_name != "TRANSFORM" or (self.name and header.device_name != self.name):
                    self.stats.other_messages += 1
                    continue
                try:
                    matrix = read_transform(body)
                except IgtlFormatError:
                    self.stats.bad_messages += 1
                    continue
                self._put(PoseSample(now, header.device_name, matrix, header.timestamp_s))

    def _put(self, pose: PoseSample) -> None:
        with self._lock:
            if len(self._queue) >= QUEUE_POSES:
                self._queue.popleft()
                self.stats.dropped += 1
            self._queue.append(pose)
            self.stats.poses += 1
