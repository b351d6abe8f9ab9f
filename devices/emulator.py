"""A protocol-v1 device on a pty, so all of Palpate runs against a real serial path.

``Emulator(link_path, generator)`` opens a pty pair (both ends raw), links the
slave's name at ``link_path`` and streams HELLO (first, again after
``HELLO_AGAIN_S``, then every ``hello_interval_s``), FRAMEs in real time from any ``FrameGenerator`` (each
frame stamped with its sample time and written at most ``send_period_s``, 5 ms,
after it, as a USB device sends a few milliseconds of frames at a time: a wake-up costs
this host about 45 us of CPU, 2 % of a core at one every 2 ms), JAW before a FRAME whose jaw gap
differs by 1 um or more from the last one sent and after every HELLO (when the
generator reports a gap: ``last_jaw_gaps_mm``, as a ``TissueSimulator`` does),
and STATUS on request. The link
can be opened before the generator exists (``open_link``: a simulator that
takes seconds to build does not delay the port). The pty is written as a USB
device is drained: as much as the kernel takes at once (one write fills it:
about 12 KB unread, a host's read takes at most 4 KB of it), the rest waits in a transmit FIFO written as soon as the pty
has room again. A precomputed cycle's stream (``devices.frame_cycle``) is one
thread: stamping a batch takes microseconds, and the thread writes the FIFO
while it waits for the next batch. Frames generated as they go have a writer
thread of their own (a 64x64 stream at 1 kHz needs the pty refilled every
millisecond, and a writer that also generated refilled it only between
batches, so one slow batch left it further behind each time); a FIFO full for ``tx_fifo_s`` of stream loses its
oldest whole packets (never part of one), counted in ``packets_dropped``; when
nobody has read at all for ``tx_fifo_s`` it keeps only its newest packet, and
starts over with a HELLO once a host reads again (joining costs no packet after
its first HELLO); until a host has read more than a pty holds unread, it waits
``JOIN_WAIT_S`` rather than ``tx_fifo_s`` before it counts the port unread, so
a host that opens the port just after the stream began joins it fresh. Faults
(``devices.faults``: bit flips, dropped bytes, garbage, stalls, disconnects,
STATUS) can be injected for tests and demos, immediately (``inject``) or on a
schedule (``faults=[Fault(...)]``). The pty itself is ``devices.pty_link``.

``SyntheticGenerator`` (``devices/synthetic.py``, importable from here too) is
the built-in signal (see its docstring and ``docs/protocol.md``).
"""

from __future__ import annotations

import queue
import random
import select
import sys
import threading
import time

import numpy as np

from devices.decoders.cycles import ReencodedCycle
from devices.decoders.v1 import V1Encoder
from devices.errors import InvalidValueError
from devices.faults import Fault
from devices.protocol import MAX_JAW_GAP_UM
from devices.pty_link import PtyLink, TxFifo
from devices.synthetic import SyntheticGenerator, default_info
from devices.types import DeviceInfo, FrameGenerator

__all__ = ["Emulator", "Fault", "SyntheticGenerator", "default_info"]

MIN_TX_FIFO_BYTES = 32768
SEND_PERIOD_S = 0.005  # frames go out in batches this long at most (the jitter's bound)
JOIN_WAIT_S = 0.02  # until a host has read PTY_UNREAD_BYTES, nobody reads after this long
HELLO_AGAIN_S = 0.05  # the second HELLO of a stream, after a start, a reconnect or a host's join
PTY_UNREAD_BYTES = 65536  # more than a pty takes with nobody reading it (about 15-20 KB)
WRITER_SWITCH_INTERVAL_S = 0.0005  # the writer needs the GIL every time the pty takes more


class Emulator:
    """Stream a ``FrameGenerator`` over a pty linked at ``link_path``: protocol v1, or what ``encoder`` writes.

    ``encoder`` (a ``devices.decoders`` wire's, e.g. ``wire.encoder(info)``) says
    how a board sends: by default protocol v1 (``devices.decoders.v1.V1Encoder``);
    a text or binary board's encoder sends its frames (and a banner at start)
    and has no HELLO, JAW or STATUS. Every fault but ``status`` works on any of them.
    """

    def __init__(
        self,
        link_path: str | PtyLink,
        generator: FrameGenerator | None = None,
        *,
        encoder=None,
        faults: list[Fault] | tuple[Fault, ...] = (),
        hello_interval_s: float = 0.5,
        tx_fifo_s: float = 0.25,
        send_period_s: float = SEND_PERIOD_S,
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
        self._encoder = encoder if encoder is not None else V1Encoder()
        for f in faults:
            self._check_fault(f)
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
        # The transmit FIFO and its state, shared by the stream thread (puts, bounds; a cycle's also
        # writes) and a generated stream's writer thread (writes); the pty's fds are opened and
        # closed under the same lock.
        self._tx = threading.Condition()
        self._backlog = TxFifo()
        self._packet_bytes = MIN_TX_FIFO_BYTES
        self._unread = False  # nobody has taken a byte from the pty for tx_fifo_s
        self._resumed = False  # a host took bytes again after _unread: the stream starts over
        self._taken_bytes = 0  # bytes the pty took since it opened: past PTY_UNREAD_BYTES a host reads it
        self._taken_s = 0.0  # monotonic time the pty last took bytes (or had nothing waiting)
        self._silent_until_s = 0.0  # a stall fault: the writer sends nothing until then
        self._writer: threading.Thread | None = None
        self._cycle_frames = None  # the encoder's cycle of a CycleGenerator's table (start)
        self._cycle_gaps_um: np.ndarray | None = None  # its jaw gaps in whole um (-1 unknown)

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
        packet = info.rows * info.cols * info.films * 2 + 22 + 80
        self._packet_bytes = packet  # a frame, encoded, with room to spare
        self._tx_fifo_bytes = max(MIN_TX_FIFO_BYTES, int(self._tx_fifo_s * info.sample_rate_hz * packet))
        self.open_link()
        cycle = getattr(self.generator, "cycle", None)
        # a generator of a precomputed cycle: its frames encoded once, then stamped as they go
        self._cycle_frames = None if cycle is None else self._encoder.cycle(cycle.counts)
        self._cycle_gaps_um = None if cycle is None or cycle.jaw_gaps_mm is None else _to_um(cycle.jaw_gaps_mm)
        with self._tx:
            self._backlog.reset(self._encoder.start())  # v1: a delimiter, so a listening receiver decodes HELLO
        self._stop.clear()
        if self._cycle_frames is None:  # frames generated as they go: a writer refills the pty meanwhile
            if sys.getswitchinterval() > WRITER_SWITCH_INTERVAL_S:
                sys.setswitchinterval(WRITER_SWITCH_INTERVAL_S)  # lowered, never raised
            self._writer = threading.Thread(target=self._write_loop, name=f"Emulator({self.link_path}) writer",
                                            daemon=True)
            self._writer.start()
        self._thread = threading.Thread(target=self._run, name=f"Emulator({self.link_path})", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with self._tx:
            self._tx.notify_all()
        for attr in ("_thread", "_writer"):
            thread = getattr(self, attr)
            if thread is not None:
                thread.join(timeout=5.0)
                setattr(self, attr, None)
        self._close_pty()

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def inject(self, fault: Fault | str) -> None:
        """Apply a fault now (thread-safe): a ``Fault`` or its ``--fault`` text."""
        fault = Fault.parse(fault) if isinstance(fault, str) else fault
        self._check_fault(fault)
        self._requests.put(fault)

    def _check_fault(self, fault: Fault) -> None:
        if fault.kind == "status" and not self._encoder.sends_status:
            raise InvalidValueError("fault status: this board's wire format has no STATUS messages "
                                    "(only palpate-v1 does)")

    # ---------------------------------------------------------------- pty

    def _open_pty(self) -> None:
        with self._tx:
            self._pty.open()
            self._unread = self._resumed = False
            self._taken_bytes = 0
            self._taken_s = time.monotonic()
            self._backlog.reset(self._encoder.start())  # v1: a delimiter, so a listening receiver decodes HELLO
            self._tx.notify_all()

    def _close_pty(self) -> None:
        with self._tx:  # never while the writer writes: its fd number could be reused
            self._pty.close()
            self._backlog.reset()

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
        self._taken_s = start_s
        self._unread = False
        seq = 0
        frame_index = 0  # frames of device time elapsed since the epoch
        next_hello_s = start_s
        first_hello = True  # the next HELLO is the stream's first since it (re)started
        pending_flips = pending_drops = 0
        resume_s = 0.0
        reopen_s = None
        jaw_um: int | None = None  # the gap the host was last told (a generator with a jaw encoder)
        batch_s = 0.0  # frames are generated no sooner than this (one batch per send_period_s)
        while not self._stop.is_set():
            now = time.monotonic()
            faults = self._due_faults(now - start_s)
            out = _Batch()
            for f in faults:
                if f.kind == "bitflip":
                    pending_flips += int(f.value)
                elif f.kind == "drop":
                    pending_drops += int(f.value)
                elif f.kind == "garbage":
                    out.add(self._rng.randbytes(int(f.value)))
                elif f.kind == "stall":
                    resume_s = max(resume_s, now + f.value)
                elif f.kind == "disconnect" and reopen_s is None:
                    self._close_pty()
                    self.disconnected_at_s = time.monotonic()
                    reopen_s = now + f.value
                elif f.kind == "status":
                    seq += out.add(self._encoder.status(int(f.value), f.text or _status_text(int(f.value)), seq,
                                                        _device_time_us(frame_index, rate)))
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
                first_hello = True
                jaw_um = None
                continue
            due = int((now - self.epoch_monotonic_s) * rate) + 1 - frame_index
            if now < resume_s:
                self._silent_until_s = resume_s
                if due > 0:  # the device keeps sampling while its link is silent
                    self._next_frames(due)
                    frame_index += due
                self._stop.wait(min(0.005, resume_s - now))
                continue
            if self._rejoined():
                next_hello_s = now  # a host reads again: what it reads first is a HELLO
                first_hello = True
            if now >= next_hello_s:
                seq += out.add(self._encoder.hello(info, seq, _device_time_us(frame_index, rate)))
                # the first HELLO of a stream may land in the pty while a host opens it, before its
                # open flushes the input (pyserial's does): a second one soon after, then periodic
                next_hello_s = now + (min(HELLO_AGAIN_S, self._hello_interval_s) if first_hello
                                      else self._hello_interval_s)
                first_hello = False
                if jaw_um is not None:  # with every HELLO, for a host that joins mid-stream
                    seq += out.add(self._encoder.jaw(jaw_um, seq, _device_time_us(frame_index, rate)))
            if due > 0 and now < batch_s:
                due = 0  # woken because the pty took more: write what waits, generate at the batch's time
            if due > 0:
                batch_s = now + self._send_period_s
                due = min(due, max(1, int(rate * 0.1)))
                packets, rows, gaps = self._next_frames(due)
                times = np.rint((frame_index + np.arange(due)) * (1e6 / rate)).astype(np.uint64)
                seqs, jaws = seq, {}  # the frames' sequence numbers; frame -> the JAW before it
                if gaps is not None:
                    seqs = []
                    for i, gap_um in enumerate(gaps.tolist()):
                        if gap_um >= 0 and gap_um != jaw_um:  # the gap moved by 1 um or more: a JAW first
                            jaw_um = gap_um
                            packet = self._encoder.jaw(jaw_um, seq, int(times[i]))
                            if packet:  # a board format without JAW sends none, and numbers only its frames
                                jaws[i] = packet
                                seq += 1
                        seqs.append(seq)
                        seq += 1
                else:
                    seq += due
                out.add_frames(packets, rows, seqs, times, jaws)
                frame_index += due
                self.frames_sent += due
            if out:
                if pending_flips:
                    out.flip(self._rng, pending_flips)
                    pending_flips = 0
                if pending_drops:
                    out.drop(self._rng, pending_drops)
                    pending_drops = 0
                self.packets_sent += len(out.ends)
            self._queue(out, now)
            # until the next frame is due (batching frames over send_period_s)
            next_send_s = max(self.epoch_monotonic_s + frame_index / rate, batch_s)
            self._idle(max(0.0, min(next_send_s - time.monotonic(), next_hello_s - now, 0.05)))

    def _idle(self, timeout_s: float) -> None:
        """Wait ``timeout_s`` for the next batch; without a writer thread, write what waits as the pty takes it.

        A cycle's batch costs microseconds to stamp, so one thread both stamps and
        writes, as the floor in ``benchmarks/bench_emulator.py`` does: no second
        thread to wake, no GIL or lock handed between two (the lock is then
        uncontended: only this thread writes, opens and closes the pty).
        """
        if self._writer is not None:
            self._stop.wait(timeout_s)
            return
        until_s = time.monotonic() + timeout_s
        with self._tx:
            master = self._pty.fds[0]
            if self._backlog and master >= 0 and not self._resumed and time.monotonic() >= self._silent_until_s:
                self._write_locked(master, until_s)
        left_s = until_s - time.monotonic()
        if left_s > 0:
            self._stop.wait(left_s)

    def _next_frames(self, n: int):
        """Take the next ``n`` frames of the generator: ``(packets, rows, gaps)``, ``packets.frames_into(out, ends,
        rows, seqs, times)`` giving their packets (``devices.decoders.cycles``), and their jaw gaps in whole um
        (-1 unknown; None: the generator has no jaw).

        A cycle's frames are rows of its table, already encoded; any other
        generator's are generated here and encoded when sent.
        """
        if self._cycle_frames is not None:
            rows = self.generator.take(n)
            gaps = None if self._cycle_gaps_um is None else self._cycle_gaps_um[rows]
            return self._cycle_frames, rows, gaps
        info = self.generator.info
        counts = np.ascontiguousarray(self.generator.generate(n), dtype="<i2")
        if counts.shape != (n, *info.shape):
            raise InvalidValueError(f"generator returned shape {counts.shape}, expected {(n, *info.shape)}")
        gaps = self.generator.last_jaw_gaps_mm()
        gaps = None if gaps is None or len(gaps) != n else _to_um(gaps)
        return ReencodedCycle(self._encoder, counts), np.arange(n), gaps

    def _due_faults(self, elapsed_s: float) -> list[Fault]:
        if not self._schedule and self._requests.empty():
            return []  # the common case, once a wake-up: no exception raised and caught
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

    def _queue(self, out: _Batch, now: float) -> None:
        """Put ``out`` in the transmit FIFO, bound it by whole packets, and write what the pty takes now.

        What the pty does not take now the writer thread writes when it has room (at
        16x8 the pty takes every batch whole and the writer never wakes).

        While nobody reads, the FIFO keeps only its newest packet, as a device whose
        host stopped polling overwrites its FIFO: a host that opens the port then reads
        the stream from where it joins (``_rejoined``), not a backlog the FIFO is
        losing packets from as it drains.
        """
        with self._tx:
            if self._pty.fds[0] < 0:
                self._backlog.reset()
                return
            if not self._backlog:
                self._taken_s = now  # nothing waited: nobody is behind
            if out:
                self._backlog.put(out.data, out.ends)
            # A stall fault's silence is the device's, not a host that stopped reading. Until a
            # host has drained a backlog, what the kernel took may be all it will take: after
            # JOIN_WAIT_S the FIFO keeps its newest packet, so that a host opening the port a
            # moment after the stream began joins it fresh, with a HELLO, not behind a backlog
            # of up to tx_fifo_s it could only drain faster than the stream.
            host_seen = self._taken_bytes > PTY_UNREAD_BYTES
            patience_s = self._tx_fifo_s if host_seen else min(self._tx_fifo_s, JOIN_WAIT_S)
            if not self._unread and now - max(self._taken_s, self._silent_until_s) > patience_s:
                self._unread = True  # nobody has read for patience_s
            self.packets_dropped += self._backlog.bound(self._packet_bytes if self._unread
                                                        else self._tx_fifo_bytes)
            if self._backlog and not self._resumed and now >= self._silent_until_s:
                self._write_locked(self._pty.fds[0])
            if self._backlog:
                self._tx.notify()

    def _write_locked(self, master: int, until_s: float | None = None) -> None:
        """Write what the pty takes of the FIFO (the lock held; with ``until_s``, waiting for room until
        then); a host taking bytes again is noted."""
        waiting = len(self._backlog)
        try:
            taken_s = self._backlog.write_to(master, until_s)
        except (OSError, ValueError):  # the pty is being torn down
            self._backlog.reset()
            return
        if taken_s is not None:
            self._taken_bytes += waiting - len(self._backlog)
            self._taken_s = taken_s
            if self._unread:
                self._unread = False
                self._resumed = True

    def _rejoined(self) -> bool:
        """True once after a host took bytes again when nobody had for ``tx_fifo_s``.

        The writer then waits; what was queued since (no host has its HELLO yet) is
        lost here, counted, and the stream starts over with a HELLO: joining costs no
        packet after the first HELLO.
        """
        with self._tx:
            if not self._resumed:
                return False
            self.packets_dropped += self._backlog.bound(0)
            self._resumed = False
            self._tx.notify()
            return True

    def _write_loop(self) -> None:
        """The writer thread: what waits goes to the pty as soon as it has room (select on the master)."""
        with self._tx:
            while not self._stop.is_set():
                master = self._pty.fds[0]
                silent_s = self._silent_until_s - time.monotonic()
                if master < 0 or not self._backlog or silent_s > 0 or self._resumed:
                    self._tx.wait(min(0.05, silent_s) if silent_s > 0 else 0.05)
                    continue
                self._write_locked(master)
                if self._backlog:  # the pty is full: wait for room without the lock
                    self._tx.release()
                    try:
                        select.select([], [master], [], 0.05)
                    except (OSError, ValueError):  # closed meanwhile: the loop looks again
                        time.sleep(0.001)
                    finally:
                        self._tx.acquire()


class _Batch:
    """What one pass of the stream thread sends: bytes, and where each unit (packet, line, frame) ends."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.ends: list[int] = []

    def __len__(self) -> int:
        return len(self.data)

    def add(self, unit: bytes) -> int:
        """Queue a unit; 1 if it holds bytes (a packet a sequence number counts), else 0 (a board format
        without HELLO, JAW or STATUS numbers only its frames)."""
        if not unit:
            return 0
        self.data += unit
        self.ends.append(len(self.data))
        return 1

    def add_frames(self, packets, rows: np.ndarray, seqs, times: np.ndarray, jaws: dict[int, bytes]) -> None:
        """Queue frames straight from their cycle's ``frames_into`` (their bytes copied once), each after the
        JAW ``jaws`` holds for it, if any."""
        packets.frames_into(self.data, self.ends, rows, seqs, times, jaws)

    def flip(self, rng: random.Random, bits: int) -> None:
        for _ in range(bits):
            i = rng.randrange(len(self.data))
            self.data[i] ^= 1 << rng.randrange(8)

    def drop(self, rng: random.Random, count: int) -> None:
        """Delete ``count`` random bytes; the units keep their ends (shifted), a unit emptied goes."""
        for _ in range(min(count, len(self.data))):
            i = rng.randrange(len(self.data))
            del self.data[i]
            self.ends = [e - 1 if e > i else e for e in self.ends]
        self.ends = sorted({e for e in self.ends if e > 0})


def _to_um(gaps_mm) -> np.ndarray:
    """Jaw gaps in whole um (-1 unknown: NaN or negative), as JAW packets carry them."""
    gaps = np.asarray(gaps_mm, dtype=float)
    um = np.clip(np.round(np.nan_to_num(gaps, nan=-1.0) * 1000.0), -1, MAX_JAW_GAP_UM)
    return np.where(np.isfinite(gaps) & (gaps >= 0), um, -1).astype(np.int64)


def _device_time_us(frame_index: int, rate_hz: float) -> int:
    return int(round(frame_index * 1e6 / rate_hz))


def _status_text(code: int) -> str:
    return {0: "ok", 1: "over-range", 2: "amplifier saturated", 3: "low supply",
            SENSOR_FAULT_STATUS: "emulated sensor fault"}.get(code, "vendor status")


SENSOR_FAULT_STATUS = 25  # the STATUS code an emulator announces an injected sensor fault with (its truth)
