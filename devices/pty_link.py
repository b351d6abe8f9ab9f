"""A pseudo-terminal linked at a path: the emulator's serial port, with nothing heavier than ``os``.

``PtyLink(path).open()`` creates a pty pair (both ends raw, the master
non-blocking) and links the slave's device name at ``path``; ``close()``
removes the link (only if it still points at this pty) and closes both ends.
It imports no numpy, so ``palpate emulate`` creates its port before it loads
anything else (a tissue simulator takes seconds to build). A path that holds
anything but a stale link to a pty is never replaced.
"""

from __future__ import annotations

import bisect
import contextlib
import fcntl
import os
import select
import threading
import time
import tty

from devices.errors import InvalidValueError


class PtyLink:
    """One pty at a time behind ``path``; reopening after ``close`` makes a new pty (a replug)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.path.abspath(os.fspath(path))
        self._lock = threading.Lock()
        self._master = self._slave = -1
        self.slave_path = ""
        self.connections = 0

    @property
    def fds(self) -> tuple[int, int]:
        """``(master, slave)``; ``(-1, -1)`` while closed."""
        with self._lock:
            return self._master, self._slave

    @property
    def connected(self) -> bool:
        return self.fds[0] >= 0

    def check_path(self) -> None:
        """Refuse to replace anything but a (stale) link to a pty."""
        path = self.path
        if os.path.islink(path):
            if os.readlink(path).startswith("/dev/pts/"):
                return
            raise InvalidValueError(f"--link {path} is a symlink to {os.readlink(path)}, not to a pty; "
                                    "choose another path")
        if os.path.lexists(path):
            raise InvalidValueError(f"--link {path} already exists and is not an emulator link; "
                                    "choose another path")

    def open(self) -> None:
        self.check_path()
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        name = os.ttyname(slave)
        tmp = f"{self.path}.{os.getpid()}.tmp"
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, self.path)
        except OSError as exc:  # a missing or read-only directory: no fds left open, no tmp link left
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            for fd in (master, slave):
                os.close(fd)
            raise InvalidValueError(
                f"--link {self.path}: cannot create the link ({exc.strerror or exc})") from None
        with self._lock:
            self._master, self._slave = master, slave
        self.slave_path = name
        self.connections += 1

    def close(self) -> None:
        with self._lock:
            master, slave = self._master, self._slave
            self._master = self._slave = -1
        if master < 0:
            return
        self.remove_link()
        for fd in (master, slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def remove_link(self) -> None:
        """Remove the link if it still points at this pty, nothing else; takes no lock
        (a signal handler on the thread that holds it calls this before it exits)."""
        with contextlib.suppress(OSError):
            if self.slave_path and os.readlink(self.path) == self.slave_path:
                os.unlink(self.path)


class TxFifo:
    """What waits to go out on the pty, as a device's transmit FIFO: whole units (packets, lines, frames) in order.

    ``put(data, ends)`` queues bytes and where in them each unit ends (default:
    after each 0x00, protocol v1's delimiter). ``write_to(fd)`` writes as much
    as the (non-blocking) fd takes, without copying and in amortised O(1)
    however long the FIFO (a ``del`` from the front of a megabyte buffer per
    4 KiB write would make the writer CPU-bound exactly when a reader fell
    behind). ``bound(n)`` keeps at most ``n`` bytes by losing the oldest whole
    units, never the rest of one whose head is on the wire.
    """

    _COMPACT_BYTES = 1 << 20

    def __init__(self) -> None:
        self._buf = bytearray()
        self._head = 0  # bytes of _buf already written
        self._ends: list[int] = []  # offsets in _buf where units end, ascending
        self._e0 = 0  # index of the first end beyond _head
        self._mid_packet = False  # the fd got the head of the first waiting unit already

    def __len__(self) -> int:
        return len(self._buf) - self._head

    def reset(self, data: bytes = b"") -> None:
        """Empty it (a new connection), optionally starting with ``data`` (one unit)."""
        self._buf[:] = data
        self._head = 0
        self._ends = [len(data)] if data else []
        self._e0 = 0
        self._mid_packet = False

    def put(self, data: bytes | bytearray, ends=None) -> None:
        """Queue ``data``; ``ends``: offsets in it where units end (None: after each 0x00)."""
        if not data:
            return
        base = len(self._buf)
        self._buf += data
        if ends is not None:
            self._ends.extend(base + int(e) for e in ends)
            return
        at = self._buf.find(0, base)
        while at >= 0:
            self._ends.append(at + 1)
            at = self._buf.find(0, at + 1)

    def write_to(self, fd: int, until_s: float | None = None) -> float | None:
        """Write until the fd would block (with ``until_s``: until it is empty, waiting for room until then).

        Returns the monotonic time the fd last took bytes, None if it took none.
        OSError other than EAGAIN/EINTR propagates. While it waits for room the
        loop does only the write and the poll: a 64x64 stream at 1 kHz wakes
        it thousands of times a second, each for a few kilobytes.
        """
        head = start = self._head
        end = len(self._buf)
        taken_s = None
        mark = head  # head when the fd last said it would block
        room = None  # a poll for room, made the first time the fd is full
        with memoryview(self._buf) as view:
            while head < end:
                try:
                    written = os.write(fd, view[head:])
                except (BlockingIOError, InterruptedError):
                    written = -1
                if written == 0:
                    break
                if written > 0:
                    head += written
                    if head >= end:
                        break
                # a pty takes all it has room for in one write: it is full now
                if until_s is None:
                    break
                now_s = time.monotonic()
                if head > mark:
                    taken_s, mark = now_s, head
                if now_s >= until_s:
                    break
                if room is None:
                    room = select.poll()
                    room.register(fd, select.POLLOUT)
                if not room.poll((until_s - now_s) * 1000.0):
                    break
        if head > mark:
            taken_s = time.monotonic()
        if head == start:
            return None
        self._head = head
        self._e0 = bisect.bisect_right(self._ends, head, lo=self._e0)  # the first end beyond head
        self._mid_packet = not (self._e0 > 0 and self._ends[self._e0 - 1] == head)
        if head >= len(self._buf):
            self.reset()
        elif head > self._COMPACT_BYTES:
            del self._buf[:head]
            self._ends = [e - head for e in self._ends[self._e0:]]
            self._e0 = 0
            self._head = 0
        return taken_s

    def bound(self, max_bytes: int) -> int:
        """Lose the oldest whole waiting units beyond ``max_bytes``; returns how many were lost."""
        excess = len(self) - max_bytes
        if excess <= 0:
            return 0
        start = self._head
        first = self._e0  # index of the first end beyond start
        if self._mid_packet:  # the rest of the unit on the wire stays
            if first >= len(self._ends):
                return 0
            start = self._ends[first]
            first += 1
        k = bisect.bisect_left(self._ends, start + excess, lo=first)
        cut = self._ends[k] if k < len(self._ends) else len(self._buf)
        lost = min(k + 1, len(self._ends)) - first
        del self._buf[start:cut]
        removed = cut - start
        self._ends[first:] = [e - removed for e in self._ends[first + lost:]]
        return lost
