"""``SerialSource``: a protocol-v1 sensor on a serial port, surviving unplugging.

One worker thread owns the port (opened and configured by pyserial). On a quiet
line it blocks in ``select`` with a short timeout (no busy loop); while data
flows it naps between reads so that about 3 KiB gather, at most ``coalesce_s``
(8 ms): a 1 kHz 16 x 8 stream costs one wake-up per five or six frames rather
than one per frame; a tty read returns at most 4 KiB (its line discipline's
buffer), so a read that comes back full is followed at once by more reads, taken
together (up to 64 KiB) before the decoder sees them. Bytes go to a decoder
(``devices.decoders``: protocol v1's ``StreamDecoder`` by default, or the one a
device file's ``[wire]`` makes for a text or binary board; a fresh one per
connection); ``FrameBlock``s go to the consumer through a bounded queue.
Arrival time is ``time.monotonic()`` right after the read. States:

- CONNECTING: the port is open (or being reopened) and no HELLO has arrived yet
  (a board described by its device file is described at once);
- STREAMING: valid packets (frames, lines) of a described device are arriving;
- STALLED: the port is open but nothing valid for ``stall_timeout_s`` (250 ms, or
  the ``[wire]`` section's: a slow board's frames may be further apart);
- DISCONNECTED: the port is gone (read error, path removed); the worker retries
  the same path with a capped exponential backoff and, when it reappears, goes
  back to CONNECTING (a reconnect) with a fresh decoder and a flushed input
  buffer (pyserial's ``open()`` flushes it), so nothing left in the old link is
  delivered as new;
- STOPPED: after ``stop()``.

Blocks from different connections or different HELLOs are never merged: each
carries the ``epoch`` it arrived in and ``read`` returns one epoch at a time.

What a reconnect does not read is counted, never lost unseen: the packets the
device sent before the port was reopened, and those the open's flush discarded
(about 0.25 s of an emulator's stream after a replug), are told by the first
packet read: its ``seq`` says how many the device numbered before it, since its
restart or since the previous connection's last packet
(``stats.unread_at_reconnect``); frames read before the connection's first HELLO
are ``skipped_before_hello``. The state change to STREAMING after a reconnect
gives both counts as its reason (``probe`` prints it, a log keeps it as the
``state`` event's text, the window's status bar shows the sum as skipped).

``start()`` lowers the interpreter's switch interval to ``READER_SWITCH_INTERVAL_S``
(never raises it). The worker needs the GIL after every read, and a read returns
at most 4 KiB, a quarter of a 64x64 frame: such a stream at 1 kHz takes about
4000 reads a second. While another thread runs Python, CPython hands the GIL to
a waiting thread only once per switch interval (5 ms by default): beside a busy
window the reader fell behind and the device's transmit FIFO overflowed. At
0.5 ms it keeps up with a thread busy most of the time; not with one that never
pauses (``python -m benchmarks.run link`` measures both).
"""

from __future__ import annotations

import math
import os
import select
import sys
import time
from collections.abc import Callable

import serial

from devices.decoders import Decoder
from devices.errors import DeviceError, InvalidValueError
from devices.protocol import StreamDecoder
from devices.threaded_source import ThreadedSource, short_reason
from devices.types import DeviceInfo, FrameBlock, SourceState, StatusMessage

DEFAULT_BAUDRATE = 2_000_000
STALL_TIMEOUT_S = 0.25
READ_TIMEOUT_S = 0.025
COALESCE_S = 0.008
# a read from a tty returns at most its line discipline's 4 KiB: a napping reader keeps each read below
TTY_BUFFER_BYTES = 4096
TARGET_READ_BYTES = 3072
MAX_READ_BYTES = 65536
READER_SWITCH_INTERVAL_S = 0.0005  # see the module's docstring


class SerialSource(ThreadedSource):
    """A ``FrameSource`` reading a board on ``port_path``: protocol v1, or what ``decoder_factory`` decodes.

    ``start()`` opens the port once in the caller's thread and raises
    ``DeviceError`` naming the port if it cannot (unless ``wait_for_port``),
    then runs the worker. ``read(timeout)`` returns the frames that arrived
    since the last read as one block of a single device and connection.
    ``state_changes()`` and ``status_messages()`` drain bounded logs (newest
    ``log_limit`` kept) of state transitions and STATUS packets;
    ``parse_report()`` says what the current connection's decoder parsed and
    rejected (the first rejects with where and why). ``for_wire`` makes one
    for a device file's ``[wire]``.
    """

    checks_silence = True

    def __init__(
        self,
        port_path: str,
        *,
        decoder_factory: Callable[[], Decoder] = StreamDecoder,
        baudrate: int = DEFAULT_BAUDRATE,
        stall_timeout_s: float = STALL_TIMEOUT_S,
        read_timeout_s: float = READ_TIMEOUT_S,
        coalesce_s: float = COALESCE_S,
        max_queued_frames: int = 16384,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 0.5,
        log_limit: int = 1000,
        wait_for_port: bool = False,
    ) -> None:
        if not port_path:
            raise InvalidValueError("port_path must name a serial port, e.g. /dev/ttyACM0")
        for name, value in (("stall_timeout_s", stall_timeout_s), ("read_timeout_s", read_timeout_s),
                            ("backoff_initial_s", backoff_initial_s), ("backoff_max_s", backoff_max_s)):
            if not value > 0:
                raise InvalidValueError(f"{name} must be positive, got {value!r}")
        super().__init__(max_queued_frames=max_queued_frames, log_limit=log_limit)
        self.port_path = str(port_path)
        self.thread_name = f"SerialSource({self.port_path})"
        self._baudrate = baudrate
        self._stall_timeout_s = stall_timeout_s
        self._read_timeout_s = min(read_timeout_s, stall_timeout_s / 10)
        if not 0 <= coalesce_s <= 0.02:
            raise InvalidValueError(f"coalesce_s must be in 0..0.02 s, got {coalesce_s!r}")
        self._coalesce_s = coalesce_s
        self._backoff = (backoff_initial_s, backoff_max_s)
        self._wait_for_port = wait_for_port
        self._port: serial.Serial | None = None
        self._first_port: serial.Serial | None = None
        self._last_seq: int | None = None  # the previous connection's last packet, for a reconnect's count
        self._unread_at_join = 0  # what the newest reconnect's join did not read
        self._decoder_factory = decoder_factory
        self._decoder: Decoder | None = None  # the current connection's
        self.worker_cpu_s = 0.0  # CPU time of the worker thread, updated as it runs

    @classmethod
    def for_wire(cls, port_path: str, wire, info: DeviceInfo, *, baudrate: int | None = None,
                 **kwargs) -> SerialSource:
        """A source reading the board a device file describes: its ``[wire]`` (a ``devices.decoders`` wire)
        decodes, at its baud rate (unless ``baudrate`` is given) and stall timeout (default: 250 ms,
        or 2.5 frame periods of a slower board)."""
        stall_s = wire.stall_timeout_s or max(STALL_TIMEOUT_S, 2.5 / info.sample_rate_hz)
        return cls(port_path, decoder_factory=lambda: wire.decoder(info),
                   baudrate=wire.baudrate if baudrate is None else int(baudrate),
                   stall_timeout_s=stall_s, **kwargs)

    def parse_report(self) -> dict:
        """What the current connection's decoder has parsed and rejected (``palpate probe`` prints it)."""
        decoder = self._decoder
        if decoder is None:
            return {"packets": 0, "frames": 0, "rejected": 0, "first_rejects": []}
        return {"packets": decoder.packets, "frames": decoder.frames, "rejected": decoder.corrupt,
                "first_rejects": [str(r) for r in list(decoder.rejects.first)], **decoder.report()}

    def start(self) -> None:
        if self._thread is not None:
            return
        self._set_state(SourceState.CONNECTING, f"opening {self.port_path}")
        if sys.getswitchinterval() > READER_SWITCH_INTERVAL_S:
            sys.setswitchinterval(READER_SWITCH_INTERVAL_S)
        self._first_port = None
        try:
            self._first_port = self._open()
        except DeviceError:
            if not self._wait_for_port:
                self._set_state(SourceState.STOPPED, "could not open the port")
                raise
            self._set_state(SourceState.DISCONNECTED, f"{self.port_path} not available; waiting for it")
        super().start()

    def stop(self) -> None:
        super().stop()
        self._thread = None

    def _interrupt(self) -> None:
        port = self._port
        if port is not None:
            try:
                port.cancel_read()
            except Exception:  # noqa: BLE001 - the port may already be gone; stopping anyway
                pass

    # ---------------------------------------------------------------- worker

    def _open(self) -> serial.Serial:
        if not os.path.exists(self.port_path):
            raise DeviceError(
                f"serial port {self.port_path}: not found; plug the sensor in or check the path "
                "(`palpate devices` lists ports)"
            )
        try:
            port = serial.Serial(self.port_path, baudrate=self._baudrate, timeout=self._read_timeout_s,
                                 exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"serial port {self.port_path}: cannot open ({short_reason(exc)})") from None
        # pyserial's open has flushed the input already; flushing again here lost the HELLO that a
        # device sends the moment the flush makes room (the emulator's, after nobody read): half a
        # second of frames skipped until the next one. What a flush discards is counted from seq.
        return port

    def _run(self) -> None:
        port, self._first_port = self._first_port, None
        cpu0 = time.thread_time()
        backoff = self._backoff[0]
        connected_before = port is not None
        try:
            while not self._stopping.is_set():
                if port is None:
                    self._stopping.wait(backoff)
                    if self._stopping.is_set():
                        break
                    try:
                        port = self._open()
                    except DeviceError:
                        backoff = min(backoff * 2, self._backoff[1])
                        self.worker_cpu_s = time.thread_time() - cpu0
                        continue
                    backoff = self._backoff[0]
                    if connected_before:
                        with self._lock:
                            self._stats.reconnects += 1
                        self._set_state(SourceState.CONNECTING, f"reconnected to {self.port_path}")
                    else:
                        self._set_state(SourceState.CONNECTING, f"opened {self.port_path}")
                    connected_before = True
                self._port = port
                reason = self._stream(port, cpu0, reconnect=self._reconnects_seen())
                self._port = None
                try:
                    port.close()
                except Exception:  # noqa: BLE001 - closing a vanished port
                    pass
                port = None
                if reason is not None:
                    self._set_state(SourceState.DISCONNECTED, reason)
        finally:
            if port is not None:
                port.close()
            self._port = None
            self.worker_cpu_s = time.thread_time() - cpu0

    def _reconnects_seen(self) -> bool:
        with self._lock:
            return self._stats.reconnects > 0

    def _stream(self, port: serial.Serial, cpu0: float, reconnect: bool = False) -> str | None:
        """Read one connection until it fails (returns the reason) or stop() (returns None)."""
        decoder = self._decoder = self._decoder_factory()
        joined = not reconnect  # the first connection's join is not counted: nothing was recording it
        with self._lock:
            skipped_at_start = self._stats.skipped_before_hello
        self._new_epoch()
        self._describe(None)
        last_valid_s = time.monotonic()
        counted = (0, 0, 0, 0)
        fd = _posix_fd(port)
        nap_s = 0.0
        rate = ByteRate()
        while not self._stopping.is_set():
            try:
                data = self._read_posix(fd, nap_s) if fd is not None else self._read_pyserial(port)
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._stopping.is_set():
                    return None
                return f"{self.port_path}: {short_reason(exc)}"
            now = time.monotonic()
            if data:
                # nap so that about TARGET_READ_BYTES gather at the stream's recent rate, never longer
                # than coalesce_s; a read that emptied a full tty buffer means we are behind: read on
                rate.add(len(data), now)
                if len(data) >= TTY_BUFFER_BYTES - 256:
                    nap_s = 0.0
                else:
                    nap_s = min(self._coalesce_s, TARGET_READ_BYTES / rate.bytes_per_s)
            else:
                nap_s = 0.0
            if data:
                packets_before = decoder.packets
                events = decoder.feed(data, now)
                if decoder.packets != packets_before:
                    last_valid_s = now
                self._deliver(events, decoder, counted)
                counted = (decoder.corrupt, decoder.dropped, decoder.skipped_before_hello, decoder.dropped_inferred)
                if not joined and decoder.last_seq is not None:
                    joined = True
                    self._count_unread(decoder)
                if decoder.packets != packets_before:
                    streaming = decoder.info is not None
                    why = "packets arriving" if streaming else "waiting for HELLO"
                    if streaming and reconnect and self._state is not SourceState.STREAMING:
                        why += self._join_text(skipped_at_start)
                    self._set_state(SourceState.STREAMING if streaming else SourceState.CONNECTING, why)
            if now - last_valid_s > self._stall_timeout_s:
                if not os.path.exists(self.port_path):
                    return f"{self.port_path} disappeared"
                self._set_state(SourceState.STALLED,
                                f"no valid packet for {self._stall_timeout_s * 1000:.0f} ms")
            self.worker_cpu_s = time.thread_time() - cpu0
        if decoder.last_seq is not None:
            self._last_seq = decoder.last_seq
        return None

    def _count_unread(self, decoder: Decoder) -> None:
        """At a reconnect's first packet: how many the device numbered before it, counted as unread.

        A device that kept counting through the outage: the packets between the previous
        connection's last and this first one; a restarted device (its seq went back): its seq, the
        packets it sent since it started. Both are what the device sent while the port was closed.
        """
        modulus = decoder.seq_modulus
        first = (decoder.last_seq - (decoder.packets - 1) - decoder.dropped) % modulus
        ahead = None if self._last_seq is None else (first - self._last_seq - 1) % modulus
        unread = ahead if ahead is not None and ahead < modulus // 2 else first
        self._unread_at_join = unread
        with self._lock:
            self._stats.unread_at_reconnect += unread

    def _join_text(self, skipped_at_start: int) -> str:
        """The reason's tail when a reconnected device streams: what its join did not read."""
        unread = self._unread_at_join
        with self._lock:
            skipped = self._stats.skipped_before_hello - skipped_at_start
        return (f" after the reconnect; not read: {unread} packets the device sent before the port "
                f"was read again, {skipped} frames before its first HELLO")

    def _read_posix(self, fd: int, nap_s: float) -> bytes:
        """What is waiting on ``fd``: while data flows, after a nap of ``nap_s``; else block in select.

        One wake-up per few frames at 1 kHz instead of one per frame, and a
        quiet line costs one select per ``read_timeout_s``.
        """
        if nap_s >= 0.0005:
            time.sleep(nap_s)
            try:
                return _drain(fd, os.read(fd, MAX_READ_BYTES))  # b"" is "nothing yet" (VMIN = 0)
            except BlockingIOError:
                return b""
        # once stalled, nothing is time-critical until data or a hang-up wakes select
        stalled = self._state is SourceState.STALLED
        ready, _, _ = select.select([fd], [], [], 4 * self._read_timeout_s if stalled else self._read_timeout_s)
        if not ready:
            return b""
        try:
            data = os.read(fd, MAX_READ_BYTES)
        except BlockingIOError:
            return b""
        if not data:  # readable yet empty: the other end hung up
            raise DeviceError("the port reports data ready but returns none (device disconnected)")
        return _drain(fd, data)

    def _read_pyserial(self, port: serial.Serial) -> bytes:
        """Portable path (no file descriptor): pyserial's own blocking read with a timeout."""
        data = port.read(1)
        if data:
            if self._coalesce_s:
                self._stopping.wait(self._coalesce_s)
            waiting = port.in_waiting
            if waiting:
                data += port.read(min(waiting, MAX_READ_BYTES))
        return data

    def _deliver(self, events: list, decoder: Decoder, counted: tuple[int, int, int, int]) -> None:
        with self._changed:
            self._stats.corrupt += decoder.corrupt - counted[0]
            self._stats.dropped += decoder.dropped - counted[1]
            self._stats.skipped_before_hello += decoder.skipped_before_hello - counted[2]
            self._stats.dropped_inferred += decoder.dropped_inferred - counted[3]
            for event in events:
                if isinstance(event, FrameBlock):
                    self._push_locked(event)
                elif isinstance(event, DeviceInfo):
                    if self._info is not None:
                        self._epoch += 1  # a new HELLO: a new stream
                    self._info = event
                elif isinstance(event, StatusMessage):
                    self._statuses.append(event)


class ByteRate:
    """Bytes per second of a stream over about the last ``tau_s``: a leaky integrator, one exp per read.

    A single small read after a long wait (the kernel's worker handing over a
    few bytes) does not make a 16 MB/s stream look slow, as the bytes of one
    read over the time since the last did.
    """

    def __init__(self, tau_s: float = 0.05) -> None:
        self.tau_s = tau_s
        self._level = 0.0
        self._t = time.monotonic()

    def add(self, n: int, now: float) -> None:
        self._level = self._level * math.exp(-max(now - self._t, 0.0) / self.tau_s) + n / self.tau_s
        self._t = now

    @property
    def bytes_per_s(self) -> float:
        return max(self._level, 1.0)


def _drain(fd: int, data: bytes) -> bytes:
    """``data``, and when it filled the tty's buffer what more is waiting, up to MAX_READ_BYTES in one piece.

    A 64x64 stream fills the 4 KiB buffer four times a frame; the decoder, the queue and
    the state are then paid for once per few frames, not once per read. An empty read
    here is "nothing more yet" (the port is non-blocking, VMIN = 0), not a hang-up.
    """
    if len(data) < TTY_BUFFER_BYTES - 256:
        return data
    parts = [data]
    total = len(data)
    while total < MAX_READ_BYTES:
        try:
            more = os.read(fd, MAX_READ_BYTES - total)
        except BlockingIOError:
            break
        if not more:
            break
        parts.append(more)
        total += len(more)
        if len(more) < TTY_BUFFER_BYTES - 256:
            break
    return b"".join(parts)


def _posix_fd(port: serial.Serial) -> int | None:
    """The port's non-blocking file descriptor on POSIX, else None."""
    if os.name != "posix":
        return None
    try:
        fd = port.fileno()
    except (AttributeError, serial.SerialException, OSError):
        return None
    os.set_blocking(fd, False)
    return fd
