"""A protocol-v1 device on a pty, so all of Palpate runs against a real serial path.

``Emulator(link_path, generator)`` opens a pty pair (both ends raw), links the
slave's name at ``link_path`` and streams HELLO (first, then every
``hello_interval_s``), FRAMEs in real time from any ``FrameGenerator`` (each
frame stamped with its sample time and written at most ``send_period_s``, 2 ms,
after it, as a USB device sends in frames), and STATUS on request. The link
can be opened before the generator exists (``open_link``: a simulator that
takes seconds to build does not delay the port). The pty is written as a USB
device is drained: as much as the kernel takes at once (it holds about 20 KB
for its reader), the rest waits in a transmit FIFO that is written as soon as
the pty has room again; a FIFO full for ``tx_fifo_s`` of stream loses its
oldest whole packets (never part of one), counted in ``packets_dropped``. Faults
(``devices.faults``: bit flips, dropped bytes, garbage, stalls, disconnects,
STATUS) can be injected for tests and demos, immediately (``inject``) or on a
schedule (``faults=[Fault(...)]``). The pty itself is ``devices.pty_link``.

``SyntheticGenerator`` is the built-in signal (see its docstring and
``docs/protocol.md``).
"""

from __future__ import annotations

import queue
import random
import select
import threading
import time

import numpy as np

from devices.errors import InvalidValueError
from devices.faults import Fault
from devices.protocol import encode_frames, encode_hello, encode_status
from devices.pty_link import PtyLink, TxFifo
from devices.types import DeviceInfo, FrameGenerator

MIN_TX_FIFO_BYTES = 32768


class SyntheticGenerator:
    """A documented stand-in for tissue: every taxel vibrates at ``vibration_hz``.

    The total-force film (channel 1) sees ``amplitude_counts * sin(2 pi f t)``;
    the rigid-element film (channel 0) sees the same times a force ratio that
    varies over the array: ``ratio_min`` at the edges rising to ``ratio_max`` in
    a Gaussian bump (a hard inclusion) centred at 60 % of the jaw's length and
    the middle of its width, sigma 20 % of the array. Gaussian noise of
    ``noise_counts`` rms is added to both channels (seeded, reproducible).
    """

    def __init__(
        self,
        info: DeviceInfo,
        *,
        vibration_hz: float = 10.0,
        amplitude_counts: float = 8000.0,
        ratio_min: float = 0.08,
        ratio_max: float = 0.45,
        noise_counts: float = 20.0,
        seed: int = 0,
    ) -> None:
        self._info = info
        self.vibration_hz = vibration_hz
        self.amplitude_counts = amplitude_counts
        self.noise_counts = noise_counts
        r = (np.arange(info.rows) + 0.5) / info.rows
        c = (np.arange(info.cols) + 0.5) / info.cols
        d2 = (r[:, None] - 0.6) ** 2 + (c[None, :] - 0.5) ** 2
        self.ratio = ratio_min + (ratio_max - ratio_min) * np.exp(-d2 / (2 * 0.2**2))
        self._rng = np.random.default_rng(seed)
        self._next = 0

    @property
    def info(self) -> DeviceInfo:
        return self._info

    def generate(self, n: int) -> np.ndarray:
        t_s = (self._next + np.arange(n)) / self._info.sample_rate_hz
        self._next += n
        total = self.amplitude_counts * np.sin(2 * np.pi * self.vibration_hz * t_s)
        out = np.empty((n, self._info.rows, self._info.cols, 2))
        out[..., 1] = total[:, None, None]
        out[..., 0] = total[:, None, None] * self.ratio
        if self.noise_counts:
            out += self._rng.normal(0.0, self.noise_counts, out.shape)
        return np.clip(np.rint(out), -32768, 32767).astype(np.int16)


def default_info(rows: int = 16, cols: int = 8, rate_hz: float = 1000.0) -> DeviceInfo:
    """The emulator's DeviceInfo: a 16 x 8 array at 1 kHz, 2.5 mm pitch, 16-bit ADC over +-5 V."""
    return DeviceInfo(rows, cols, float(rate_hz), (5.0 / 32768, 5.0 / 32768), 2.5, "palpate-emulator")


class Emulator:
    """Stream a ``FrameGenerator`` as protocol v1 over a pty linked at ``link_path``."""

    def __init__(
        self,
        link_path: str | PtyLink,
        generator: FrameGenerator | None = None,
        *,
        faults: list[Fault] | tuple[Fault, ...] = (),
        hello_interval_s: float = 0.5,
        tx_fifo_s: float = 0.25,
        send_period_s: float = 0.002,
        seed: int = 0,
    ) -> None:
        self._pty = link_path if isinstance(link_path, PtyLink) else PtyLink(link_path)
        self.link_path = self._pty.path
        self.generator = generator
        if not 0 < hello_interval_s <= 1.0:
            raise InvalidValueError(f"hello_interval_s must be in (0, 1], got {hello_interval_s!r}")
        self._hello_interval_s = hello_interval_s
        if not 0 < tx_fifo_s <= 10.0:
            raise InvalidValueError(f"tx_fifo_s must be in (0, 10] s, got {tx_fifo_s!r}")
        self._tx_fifo_s = tx_fifo_s
        self._tx_fifo_bytes = MIN_TX_FIFO_BYTES
        if not 0 <= send_period_s <= 0.05:
            raise InvalidValueError(f"send_period_s must be in 0..0.05 s, got {send_period_s!r}")
        self._send_period_s = send_period_s
        self._schedule = [(f.at_s if f.at_s is not None else (f.every_s or 0.0), f) for f in faults]
        self._requests: queue.SimpleQueue[Fault] = queue.SimpleQueue()
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.epoch_monotonic_s = 0.0  # monotonic time of device time 0 for the current connection
        self.frames_sent = 0
        self.packets_sent = 0
        self.packets_dropped = 0  # whole packets the full transmit FIFO lost (nobody read them)
        self.disconnected_at_s: float | None = None  # monotonic time the last disconnect fault closed the pty
        self.reconnected_at_s: float | None = None  # monotonic time the new pty appeared at the link
        self.error: BaseException | None = None
        self._backlog = TxFifo()

    @property
    def info(self) -> DeviceInfo:
        return self.generator.info

    @property
    def connected(self) -> bool:
        return self._pty.connected

    @property
    def slave_path(self) -> str:
        return self._pty.slave_path

    @property
    def connections(self) -> int:
        return self._pty.connections

    def open_link(self) -> None:
        """Create the pty and its link now (``start`` does it if this was not called)."""
        if not self.connected:
            self._open_pty()

    def start(self, generator: FrameGenerator | None = None) -> None:
        """Stream ``generator`` (or the one given at construction; default the synthetic signal)."""
        if self._thread is not None:
            return
        if generator is not None:
            self.generator = generator
        if self.generator is None:
            self.generator = SyntheticGenerator(default_info())
        info = self.generator.info
        packet = info.rows * info.cols * info.channels * 2 + 22 + 80
        self._tx_fifo_bytes = max(MIN_TX_FIFO_BYTES, int(self._tx_fifo_s * info.sample_rate_hz * packet))
        self.open_link()
        self._backlog.reset(b"\x00")  # a delimiter first: a receiver already listening decodes HELLO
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

    def _open_pty(self) -> None:
        self._pty.open()
        self._backlog.reset(b"\x00")  # a delimiter first: a receiver already listening decodes HELLO

    def _close_pty(self) -> None:
        self._pty.close()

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
        start_s = time.monotonic()
        self.epoch_monotonic_s = start_s
        seq = 0
        frame_index = 0  # frames of device time elapsed since the epoch
        next_hello_s = start_s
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
            if due > 0:
                due = min(due, max(1, int(rate * 0.1)))
                counts = np.ascontiguousarray(self.generator.generate(due), dtype="<i2")
                if counts.shape != (due, *info.shape):
                    raise InvalidValueError(
                        f"generator returned shape {counts.shape}, expected {(due, *info.shape)}"
                    )
                times = np.rint((frame_index + np.arange(due)) * (1e6 / rate)).astype(np.uint64)
                out += encode_frames(counts, seq, times)
                seq += due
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
                self._backlog.put(out)
                self.packets_sent += out.count(0)
            self._write_backlog()
            # until the next frame is due (batching frames over send_period_s), or until the pty
            # takes more of what waits
            next_send_s = max(self.epoch_monotonic_s + frame_index / rate, now + self._send_period_s)
            self._wait(max(0.0, min(next_send_s - time.monotonic(), next_hello_s - now, 0.05)))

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

    def _write_backlog(self) -> None:
        """Write what waits, as far as the pty takes it; then bound the FIFO by whole packets."""
        master = self._pty.fds[0]
        if master < 0:
            self._backlog.reset()
            return
        try:
            self._backlog.write_to(master)
        except OSError:  # the pty is being torn down
            self._backlog.reset()
            return
        self.packets_dropped += self._backlog.bound(self._tx_fifo_bytes)

    def _wait(self, timeout_s: float) -> None:
        """Sleep ``timeout_s``, waking early when the pty can take more of a waiting backlog."""
        master = self._pty.fds[0]
        if self._backlog and master >= 0 and timeout_s > 0:
            try:
                select.select([], [master], [], timeout_s)
                return
            except (OSError, ValueError):
                pass
        time.sleep(timeout_s)


def _device_time_us(frame_index: int, rate_hz: float) -> int:
    return int(round(frame_index * 1e6 / rate_hz))


def _status_text(code: int) -> str:
    return {0: "ok", 1: "over-range", 2: "amplifier saturated", 3: "low supply"}.get(code, "vendor status")
