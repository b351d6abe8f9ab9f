"""Palpate's maps, force and events served over OpenIGTLink (docs/igtl.md), for 3D Slicer and PLUS.

Qt-free. ``IgtlServer`` is handed what a ``Session`` routes to a publisher (every
block of frames and every map the pipeline makes, as ``app.lsl_publish`` is) and
serves, to any number of clients:

- ``IMAGE`` "PalpateMap": the taxel grid, float32, the modulus in kPa (NaN no
  reading, -inf softer / +inf stiffer than measurable: the LSL map's encoding);
  a force-only sensor's taxel forces in N; all NaN while the source is not live;
- ``SENSOR`` "PalpateForce": the quasi-static grasp force, one float64, unit N;
- ``STRING`` "PalpateEvents": one JSON object per alert edge, marker and change
  of the selected taxel (docs/lsl.md's events).

One thread does every socket's I/O with non-blocking sockets and a selector;
``publish`` only encodes (once for all clients) and queues. Each client has a
bounded queue: a client that reads too slowly skips the oldest whole messages
(counted), one that reads nothing for ``stall_drop_s`` is dropped (counted), one
that vanishes is closed at once. What a client sends is read and framed (GET_ and
STT_ requests are accepted: everything is always sent); anything that is not
OpenIGTLink costs one log line and that client's connection.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from app.publishers import alert_event, selection_event
from devices.igtl import (
    IgtlFormatError,
    MessageReader,
    image_body,
    pack_message,
    sensor_body,
    sensor_unit,
    string_body,
    timestamp_field,
)
from devices.igtl.framing import UNIT_NEWTON

DEFAULT_PORT = 18944  # OpenIGTLink's registered port, Slicer's default
LOOPBACK = "127.0.0.1"
MAP_DEVICE = "PalpateMap"
FORCE_DEVICE = "PalpateForce"
EVENTS_DEVICE = "PalpateEvents"
QUEUE_LIMIT_BYTES = 1 << 18  # per client: beyond this the oldest whole messages are skipped
# the kernel's send buffer per client, kept small: what sits there cannot be skipped, and a slow
# client should get the newest maps late by a fraction of a second, not minutes of old ones
SEND_BUFFER_BYTES = 1 << 16
STALL_DROP_S = 10.0
MAX_CLIENTS = 32
MAX_REQUEST_BYTES = 1 << 16  # a client's message bodies are requests: small
NOT_PROTECTED = ("OpenIGTLink has no authentication: anyone who can reach the port can read "
                 "the map")
_log = logging.getLogger(__name__)


@dataclass
class IgtlStats:
    """What the server did: clients seen, dropped, messages sent and skipped, bad input."""

    clients: int = 0  # connected now
    connections: int = 0  # accepted since the start
    refused: int = 0  # beyond MAX_CLIENTS
    dropped_stalled: int = 0
    dropped_bad_input: int = 0
    disconnected: int = 0  # closed by the client (or its host)
    messages_queued: int = 0  # per client
    messages_sent: int = 0
    messages_skipped: int = 0  # a slow client's oldest messages, never half a message
    maps: int = 0
    events: int = 0
    errors: list[str] = field(default_factory=list)


class _Client:
    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.reader = MessageReader(max_body_bytes=MAX_REQUEST_BYTES)
        self.queue: collections.deque[memoryview] = collections.deque()
        self.queued_bytes = 0
        self.sent_of_head = 0  # bytes of queue[0] already sent
        self.waiting_since: float | None = None  # when it last had data queued and sent nothing
        self.writing = False  # registered for EVENT_WRITE


class IgtlServer:
    """An OpenIGTLink server for one Palpate session; ``close()`` ends every connection."""

    def __init__(self, host: str = LOOPBACK, port: int = DEFAULT_PORT, *, source_label: str = "",
                 queue_limit_bytes: int = QUEUE_LIMIT_BYTES, send_buffer_bytes: int = SEND_BUFFER_BYTES,
                 stall_drop_s: float = STALL_DROP_S, linger_s: float = 0.0, log=None) -> None:
        self.source_label = source_label
        self.linger_s = float(linger_s)  # how long close() first waits for the clients' queues to drain
        self.queue_limit_bytes = int(queue_limit_bytes)
        self.send_buffer_bytes = int(send_buffer_bytes)
        self.stall_drop_s = float(stall_drop_s)
        self.log = log or _log.warning
        self.selected: tuple[int, int] | None = None
        self.stats = IgtlStats()
        self._wall_offset_s = time.time() - time.monotonic()
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
            family, _, _, _, address = infos[0]
            self._listener = socket.socket(family, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind(address)
            self._listener.listen(8)
        except OSError as exc:
            raise OSError(f"OpenIGTLink server cannot listen on {host}:{port}: "
                          f"{exc.strerror or exc}") from None
        self._listener.setblocking(False)
        self.host, self.port = self._listener.getsockname()[:2]
        self._clients: dict[int, _Client] = {}
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, "listen")
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._connected = threading.Event()
        self._closing = False
        self._thread = threading.Thread(target=self._serve, name="palpate-igtl", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def io_thread(self) -> threading.Thread:
        return self._thread

    def wait_for_client(self, timeout_s: float) -> bool:
        """Wait until a client connects; False after ``timeout_s``."""
        return self._connected.wait(float(timeout_s))

    # what the session hands over
    def publish(self, block, maps, map_rate_hz: float) -> None:  # noqa: ARG002 - PublisherLike
        """Serve the maps ``block`` completed (the frames themselves are not served)."""
        if not maps:
            return
        messages = []
        for m in maps:
            stamp = timestamp_field(self._arrival_s(m, block) + self._wall_offset_s)
            if m.live:
                values = m.total_force_n if m.force_only else m.modulus_or_bound_kpa()
                force = m.grasp_force_n
            else:
                values = np.full(m.force_ratio.shape, np.nan)
                force = math.nan
            messages.append(pack_message("IMAGE", MAP_DEVICE, image_body(values, m.info.pitch_mm),
                                         timestamp=stamp))
            messages.append(pack_message("SENSOR", FORCE_DEVICE,
                                         sensor_body([force], sensor_unit((UNIT_NEWTON, 1))), timestamp=stamp))
            for a in m.edges:
                messages.append(self._event_message(alert_event(a), stamp))
        self.stats.maps += len(maps)
        self._send(messages)

    @staticmethod
    def _arrival_s(m, block) -> float:
        """``time.monotonic()`` arrival of the map's newest frame (found in ``block`` by its
        device time), else now."""
        if block is not None and len(block) and m.live:
            hit = np.flatnonzero(block.device_time_us.astype(np.float64) * 1e-6 == m.device_time_s)
            if len(hit):
                return float(block.host_time_s[hit[-1]])
        return time.monotonic()

    def _event_message(self, payload: dict, stamp: int | None = None) -> bytes:
        text = json.dumps(payload, allow_nan=False, separators=(",", ":"))
        self.stats.events += 1
        if stamp is None:
            stamp = timestamp_field(time.time())
        return pack_message("STRING", EVENTS_DEVICE, string_body(text), timestamp=stamp)

    def event(self, payload: dict) -> None:
        """One event as strict JSON (non-finite numbers are null) in a STRING message."""
        self._send([self._event_message(payload)])

    def marker(self, text: str, **data) -> None:
        self.event({"kind": "marker", "text": str(text), **data})

    def select(self, taxel: tuple[int, int] | None) -> None:
        taxel = None if taxel is None else (int(taxel[0]), int(taxel[1]))
        if taxel != self.selected:
            self.selected = taxel
            self.event(selection_event(taxel))

    def _send(self, messages: list[bytes]) -> None:
        """Queue ``messages`` for every client (skipping a slow one's oldest) and wake the I/O thread."""
        with self._lock:
            for client in self._clients.values():
                for msg in messages:
                    client.queue.append(memoryview(msg))
                    client.queued_bytes += len(msg)
                    self.stats.messages_queued += 1
                while client.queued_bytes > self.queue_limit_bytes and len(client.queue) > 1:
                    # never the head once begun: a half message would break the client's framing
                    i = 1 if client.sent_of_head else 0
                    skipped = client.queue[i]
                    del client.queue[i]
                    client.queued_bytes -= len(skipped)
                    self.stats.messages_skipped += 1
                if client.queue and client.waiting_since is None:
                    client.waiting_since = time.monotonic()
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # a wake-up is already pending (or the server is closing)

    def close(self) -> None:
        """Stop serving (after up to ``linger_s`` for the queues to drain): every connection and the
        listening socket are closed."""
        if self._closing:
            return
        if self.linger_s > 0:
            self.linger(self.linger_s)
        self._closing = True
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass
        self._thread.join(timeout=5.0)
        for s in (self._wake_r, self._wake_w):
            s.close()

    def linger(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for every client's queue to drain (the end of a log)."""
        end = time.monotonic() + float(timeout_s)
        while time.monotonic() < end:
            with self._lock:
                if not any(c.queue for c in self._clients.values()):
                    return
            time.sleep(0.02)

    # the I/O thread
    def _serve(self) -> None:
        try:
            while not self._closing:
                self._update_interest()
                for key, mask in self._selector.select(timeout=0.5):
                    if key.data == "listen":
                        self._accept()
                    elif key.data == "wake":
                        self._drain_wake()
                    else:
                        client = key.data
                        if client.sock.fileno() < 0:
                            continue  # closed earlier in this round
                        if mask & selectors.EVENT_READ:
                            self._read(client)
                        if mask & selectors.EVENT_WRITE and client.sock.fileno() >= 0:
                            self._write(client)
                self._drop_stalled()
        except Exception as exc:  # noqa: BLE001 - the I/O thread must say why it stopped, not vanish
            self.stats.errors.append(f"OpenIGTLink server stopped: {exc!r}")
            self.log(f"OpenIGTLink server stopped: {exc!r}")
        finally:
            with self._lock:
                for client in list(self._clients.values()):
                    self._close_client(client)
            self._selector.close()
            self._listener.close()

    def _update_interest(self) -> None:
        with self._lock:
            for client in self._clients.values():
                want = bool(client.queue)
                if want != client.writing:
                    events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
                    self._selector.modify(client.sock, events, client)
                    client.writing = want

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # out of file descriptors, say: one line, keep serving
                self.log(f"OpenIGTLink server: cannot accept a client: {exc}")
                return
            peer = f"{addr[0]}:{addr[1]}"
            with self._lock:
                if len(self._clients) >= MAX_CLIENTS:
                    self.stats.refused += 1
                    sock.close()
                    self.log(f"OpenIGTLink client {peer} refused: {MAX_CLIENTS} clients already")
                    continue
                sock.setblocking(False)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer_bytes)
                client = _Client(sock, peer)
                self._clients[sock.fileno()] = client
                self.stats.connections += 1
                self.stats.clients = len(self._clients)
                self._selector.register(sock, selectors.EVENT_READ, client)
            self._connected.set()

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.stats.disconnected += 1
            self._drop(client)
            return
        try:
            client.reader.feed(data)  # requests (GET_IMAGE, STT_SENSOR...): everything is always sent
        except IgtlFormatError as exc:
            self.stats.dropped_bad_input += 1
            self.log(f"OpenIGTLink client {client.peer} sent something that is not OpenIGTLink "
                     f"({exc}): disconnected")
            self._drop(client)

    def _write(self, client: _Client) -> None:
        with self._lock:
            while client.queue:
                head = client.queue[0]
                try:
                    n = client.sock.send(head[client.sent_of_head:])
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    self.stats.disconnected += 1
                    self._close_client(client)
                    return
                client.waiting_since = time.monotonic()
                client.sent_of_head += n
                if client.sent_of_head < len(head):
                    return
                client.queue.popleft()
                client.queued_bytes -= len(head)
                client.sent_of_head = 0
                self.stats.messages_sent += 1
            client.waiting_since = None

    def _drop_stalled(self) -> None:
        now = time.monotonic()
        with self._lock:
            for client in list(self._clients.values()):
                if client.waiting_since is not None and now - client.waiting_since > self.stall_drop_s:
                    self.stats.dropped_stalled += 1
                    self.log(f"OpenIGTLink client {client.peer} read nothing for "
                             f"{self.stall_drop_s:g} s: disconnected")
                    self._close_client(client)

    def _drop(self, client: _Client) -> None:
        with self._lock:
            self._close_client(client)

    def _close_client(self, client: _Client) -> None:
        """Forget a client (the lock held)."""
        if self._clients.pop(client.sock.fileno(), None) is None:
            return
        try:
            self._selector.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()
        self.stats.clients = len(self._clients)
