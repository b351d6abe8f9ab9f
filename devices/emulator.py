"""A protocol-v1 device on a pty, so all of Palpate runs against a real serial path.

``Emulator(link_path, generator)`` opens a pty pair (both ends raw), links the
slave's name at ``link_path`` and streams HELLO (first, then every
``hello_interval_s``), FRAMEs in real time from any ``FrameGenerator`` (each
frame stamped with its sample time and written at most ``send_period_s``, 2 ms,
after it, as a USB device sends in frames), JAW before a FRAME whose jaw gap
differs by 1 um or more from the last one sent and after every HELLO (when the
generator reports a gap: ``last_jaw_gaps_mm``, as a ``TissueSimulator`` does),
and STATUS on request. Faults can
be injected for tests and demos, immediately (``inject``) or on a schedule
(``faults=[Fault(...)]``):

- ``bitflip`` N: flip N random bits of the next bytes written;
- ``drop`` N: delete N random bytes of the next write;
- ``garbage`` N: write a burst of N random bytes (zeros included);
- ``stall`` S: send nothing for S seconds (device time runs on, seq does not skip);
- ``disconnect`` S: close the pty and remove the link, then after S seconds open
  a new pty at the same link and start again with HELLO and seq 0 (a USB replug);
- ``status`` CODE: send a STATUS packet with that code.

``SyntheticGenerator`` (``devices/synthetic.py``, importable from here too) is
the built-in signal (see its docstring and ``docs/protocol.md``).
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import queue
import random
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.protocol import (
    KIND_FRAME,
    MAX_JAW_GAP_UM,
    encode_hello,
    encode_jaw,
    encode_packet,
    encode_status,
)
from devices.synthetic import SyntheticGenerator, default_info
from devices.types import DeviceInfo, FrameGenerator

__all__ = ["Emulator", "Fault", "SyntheticGenerator", "default_info"]

FAULT_KINDS = ("bitflip", "drop", "garbage", "stall", "disconnect", "status")
_FAULT_DEFAULTS = {"bitflip": 1, "drop": 1, "garbage": 64, "stall": 0.5, "disconnect": 1.0, "status": 1}
_COUNT_FAULTS = ("bitflip", "drop", "garbage", "status")
# Largest value per kind: a fault is a test of the receiver, not of the host's memory
# (garbage/drop bytes, flipped bits per injection), a u16 STATUS code, stalls and
# outages of at most an hour.
_FAULT_MAX = {"bitflip": 65536, "drop": 1 << 20, "garbage": 1 << 20, "stall": 3600.0,
              "disconnect": 3600.0, "status": 65535}
PTY_INPUT_BYTES = 4095


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` with its ``value`` (count of bits/bytes, seconds, or status code).

    ``every_s`` repeats it that often (None: once); ``at_s`` is the first time
    after start (default: ``every_s``, or at once for a one-shot).
    """

    kind: str
    value: float | None = None
    every_s: float | None = None
    at_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise InvalidValueError(f"fault kind {self.kind!r} is not one of {', '.join(FAULT_KINDS)}")
        value = _FAULT_DEFAULTS[self.kind] if self.value is None else self.value
        if not (math.isfinite(value) and value >= 0):
            raise InvalidValueError(f"fault {self.kind}: value must be a non-negative number, got {value!r}")
        if self.kind in _COUNT_FAULTS and value != int(value):
            raise InvalidValueError(f"fault {self.kind}: value must be a whole number, got {value!r}")
        if value > _FAULT_MAX[self.kind]:
            top = _FAULT_MAX[self.kind]
            raise InvalidValueError(f"fault {self.kind}: value must be at most "
                                    f"{top if self.kind not in _COUNT_FAULTS else int(top)}, got {value:g}")
        object.__setattr__(self, "value", value)
        if self.every_s is not None and not (math.isfinite(self.every_s) and self.every_s > 0):
            raise InvalidValueError(f"fault {self.kind}: period must be positive seconds, got {self.every_s!r}")
        if self.at_s is not None and not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise InvalidValueError(f"fault {self.kind}: start time must be >= 0 s, got {self.at_s!r}")

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND[=VALUE][@EVERY_S][+AT_S]``, e.g. ``bitflip=3@0.5``, ``disconnect=1@5``, ``stall=0.4+2``."""
        spec = text.strip()
        at_s = every_s = value = None
        try:
            if "+" in spec:
                spec, at = spec.split("+", 1)
                at_s = float(at)
            if "@" in spec:
                spec, every = spec.split("@", 1)
                every_s = float(every)
            if "=" in spec:
                spec, v = spec.split("=", 1)
                value = float(v)
        except ValueError:
            raise InvalidValueError(
                f"--fault {text!r}: expected KIND[=VALUE][@EVERY_S][+AT_S] with numbers, e.g. bitflip=3@0.5"
            ) from None
        return cls(spec.strip(), value, every_s, at_s)


class Emulator:
    """Stream a ``FrameGenerator`` as protocol v1 over a pty linked at ``link_path``."""

    def __init__(
        self,
        link_path: str,
        generator: FrameGenerator | None = None,
        *,
        faults: list[Fault] | tuple[Fault, ...] = (),
        hello_interval_s: float = 0.5,
        tx_fifo_bytes: int = 32768,
        send_period_s: float = 0.002,
        seed: int = 0,
    ) -> None:
        self.link_path = os.path.abspath(os.fspath(link_path))
        self.generator = generator if generator is not None else SyntheticGenerator(default_info())
        if not 0 < hello_interval_s <= 1.0:
            raise InvalidValueError(f"hello_interval_s must be in (0, 1], got {hello_interval_s!r}")
        self._hello_interval_s = hello_interval_s
        self._tx_fifo_bytes = int(tx_fifo_bytes)
        if not 0 <= send_period_s <= 0.05:
            raise InvalidValueError(f"send_period_s must be in 0..0.05 s, got {send_period_s!r}")
        self._send_period_s = send_period_s
        self._schedule = [(f.at_s if f.at_s is not None else (f.every_s or 0.0), f) for f in faults]
        self._requests: queue.SimpleQueue[Fault] = queue.SimpleQueue()
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self._lock = threading.Lock()
        self.slave_path = ""
        self.epoch_monotonic_s = 0.0  # monotonic time of device time 0 for the current connection
        self.frames_sent = 0
        self.packets_sent = 0
        self.connections = 0
        self.disconnected_at_s: float | None = None  # monotonic time the last disconnect fault closed the pty
        self.reconnected_at_s: float | None = None  # monotonic time the new pty appeared at the link
        self.error: BaseException | None = None
        self._backlog = bytearray()

    @property
    def info(self) -> DeviceInfo:
        return self.generator.info

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._master >= 0

    def start(self) -> None:
        if self._thread is not None:
            return
        self._open_pty()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"Emulator({self.link_path})", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_pty()

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def inject(self, fault: Fault | str) -> None:
        """Apply a fault now (thread-safe): a ``Fault`` or its ``--fault`` text."""
        self._requests.put(Fault.parse(fault) if isinstance(fault, str) else fault)

    # ---------------------------------------------------------------- pty

    def _check_link_path(self) -> None:
        """Refuse to replace anything but a (stale) link to a pty."""
        path = self.link_path
        if os.path.islink(path):
            if os.readlink(path).startswith("/dev/pts/"):
                return
            raise InvalidValueError(f"--link {path} is a symlink to {os.readlink(path)}, not to a pty; "
                                    "choose another path")
        if os.path.lexists(path):
            raise InvalidValueError(f"--link {path} already exists and is not an emulator link; "
                                    "choose another path")

    def _open_pty(self) -> None:
        self._check_link_path()
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        name = os.ttyname(slave)
        tmp = f"{self.link_path}.{os.getpid()}.tmp"
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, self.link_path)
        except OSError as exc:  # a missing or read-only directory: no fds left open, no tmp link left
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            for fd in (master, slave):
                os.close(fd)
            raise InvalidValueError(
                f"--link {self.link_path}: cannot create the link ({exc.strerror or exc})") from None
        with self._lock:
            self._master, self._slave = master, slave
        self._backlog.clear()
        self.slave_path = name
        self.connections += 1

    def _close_pty(self) -> None:
        with self._lock:
            master, slave = self._master, self._slave
            self._master = self._slave = -1
        if master < 0:
            return
        with contextlib.suppress(OSError):
            if os.path.islink(self.link_path) and os.readlink(self.link_path) == self.slave_path:
                os.unlink(self.link_path)
        for fd in (master, slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # ---------------------------------------------------------------- worker

    def _run(self) -> None:
        try:
            self._stream()
        except BaseException as exc:  # noqa: BLE001 - kept for the owner to report
            self.error = exc
            raise

    def _stream(self) -> None:
        info = self.generator.info
        rate = info.sample_rate_hz
        payload_bytes = info.rows * info.cols * info.channels * 2
        start_s = time.monotonic()
        self.epoch_monotonic_s = start_s
        seq = 0
        frame_index = 0  # frames of device time elapsed since the epoch
        next_hello_s = start_s
        jaw_um: int | None = None  # the gap the host was last told (a generator with a jaw encoder)
        pending_flips = pending_drops = 0
        resume_s = 0.0
        reopen_s = None
        while not self._stop.is_set():
            now = time.monotonic()
            faults = self._due_faults(now - start_s)
            out = bytearray()
            for f in faults:
                if f.kind == "bitflip":
                    pending_flips += int(f.value)
                elif f.kind == "drop":
                    pending_drops += int(f.value)
                elif f.kind == "garbage":
                    out += self._rng.randbytes(int(f.value))
                elif f.kind == "stall":
                    resume_s = max(resume_s, now + f.value)
                elif f.kind == "disconnect" and reopen_s is None:
                    self._close_pty()
                    self.disconnected_at_s = time.monotonic()
                    reopen_s = now + f.value
                elif f.kind == "status":
                    out += encode_status(int(f.value), _status_text(int(f.value)), seq,
                                         _device_time_us(frame_index, rate))
                    seq += 1
            if reopen_s is not None:
                if now < reopen_s:
                    self._stop.wait(min(0.01, reopen_s - now))
                    continue
                self._open_pty()
                self.reconnected_at_s = time.monotonic()
                reopen_s = None
                self.epoch_monotonic_s = now
                frame_index = 0
                seq = 0
                next_hello_s = now
                jaw_um = None
                continue
            due = int((now - self.epoch_monotonic_s) * rate) + 1 - frame_index
            if now < resume_s:
                if due > 0:  # the device keeps sampling while its link is silent
                    self.generator.generate(due)
                    frame_index += due
                self._stop.wait(min(0.005, resume_s - now))
                continue
            if now >= next_hello_s:
                out += encode_hello(info, seq, _device_time_us(frame_index, rate))
                seq += 1
                next_hello_s = now + self._hello_interval_s
                if jaw_um is not None:  # with every HELLO, for a host that joins mid-stream
                    out += encode_jaw(jaw_um, seq, _device_time_us(frame_index, rate))
                    seq += 1
            if due > 0:
                due = min(due, max(1, int(rate * 0.1)))
                counts = np.ascontiguousarray(self.generator.generate(due), dtype="<i2")
                if counts.shape != (due, *info.shape):
                    raise InvalidValueError(
                        f"generator returned shape {counts.shape}, expected {(due, *info.shape)}"
                    )
                flat = counts.reshape(due, payload_bytes // 2)
                gaps = _gaps_um(self.generator, due)
                for i in range(due):
                    t_us = _device_time_us(frame_index + i, rate)
                    if gaps is not None and gaps[i] >= 0 and gaps[i] != jaw_um:  # the gap moved: a JAW first
                        jaw_um = int(gaps[i])
                        out += encode_jaw(jaw_um, seq, t_us)
                        seq += 1
                    out += encode_packet(KIND_FRAME, seq, t_us, flat[i].tobytes())
                    seq += 1
                frame_index += due
                self.frames_sent += due
            if out:
                if pending_flips:
                    for _ in range(pending_flips):
                        i = self._rng.randrange(len(out))
                        out[i] ^= 1 << self._rng.randrange(8)
                    pending_flips = 0
                if pending_drops:
                    for _ in range(min(pending_drops, len(out))):
                        del out[self._rng.randrange(len(out))]
                    pending_drops = 0
                self._write_bytes(bytes(out))
            # sleep until the next frame is due, batching frames over send_period_s
            next_send_s = max(self.epoch_monotonic_s + frame_index / rate, now + self._send_period_s)
            time.sleep(max(0.0, min(next_send_s - time.monotonic(), next_hello_s - now, 0.05)))

    def _due_faults(self, elapsed_s: float) -> list[Fault]:
        faults = []
        while True:
            try:
                faults.append(self._requests.get_nowait())
            except queue.Empty:
                break
        keep = []
        for at_s, f in self._schedule:
            if elapsed_s >= at_s:
                faults.append(f)
                if f.every_s is not None:
                    keep.append((at_s + f.every_s, f))
            else:
                keep.append((at_s, f))
        self._schedule = keep
        return faults

    def _write_bytes(self, data: bytes) -> None:
        """Write through a small transmit FIFO, like a device's UART buffer.

        What the pty does not take now waits for the next write; once more than
        ``tx_fifo_bytes`` wait (nobody is reading, or the reader is starved), the
        oldest whole packets are lost.
        """
        with self._lock:
            master, slave = self._master, self._slave
        if master < 0:
            self._backlog.clear()
            return
        self._backlog += data
        self.packets_sent += data.count(0)
        # Put no more in the pty than its line discipline holds (4 KiB), so what
        # a slow reader has not taken waits here, in a FIFO whose size bounds
        # its age, rather than in kernel buffers, as under USB flow control.
        room = PTY_INPUT_BYTES - _input_waiting(slave)
        written = 0
        if room > 0 and self._backlog:
            try:
                written = os.write(master, self._backlog[:room])
            except (BlockingIOError, InterruptedError):
                written = 0
            except OSError:  # the pty is being torn down
                written = len(self._backlog)
        del self._backlog[:written]
        if len(self._backlog) > self._tx_fifo_bytes:
            cut = self._backlog.find(0, len(self._backlog) - self._tx_fifo_bytes)
            del self._backlog[: cut + 1 if cut >= 0 else len(self._backlog)]


def _input_waiting(fd: int) -> int:
    """Bytes the pty holds for its reader (FIONREAD on our own slave fd)."""
    try:
        return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
    except OSError:
        return 0


def _gaps_um(generator, n: int) -> np.ndarray | None:
    """The jaw gap (whole um, -1 unknown) at each of the n frames just generated, if the generator has a jaw."""
    gaps = getattr(generator, "last_jaw_gaps_mm", lambda: None)()
    if gaps is None or len(gaps) != n:
        return None
    gaps = np.asarray(gaps, dtype=float)
    um = np.clip(np.round(np.nan_to_num(gaps, nan=-1.0) * 1000.0), -1, MAX_JAW_GAP_UM)
    return np.where(np.isfinite(gaps) & (gaps >= 0), um, -1).astype(np.int64)


def _device_time_us(frame_index: int, rate_hz: float) -> int:
    return int(round(frame_index * 1e6 / rate_hz))


def _status_text(code: int) -> str:
    return {0: "ok", 1: "over-range", 2: "amplifier saturated", 3: "low supply"}.get(code, "vendor status")
