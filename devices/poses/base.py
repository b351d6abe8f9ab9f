"""``PoseThread``: the base of every pose source with a worker thread (queue, counts, start and stop).

A source writes only ``_run()`` (until ``self._stop`` is set, sleeping while
nothing arrives, never spinning) and hands each pose to ``_put``, which refuses
an absurd one (counted, the first few said in a line) and keeps the rest in a
bounded queue (the oldest dropped and counted) for ``read()``.
"""

from __future__ import annotations

import collections
import logging
import threading

from devices.poses.sample import BadInput, PoseSample, PoseStats, absurd

QUEUE_POSES = 65536
_log = logging.getLogger(__name__)


class PoseThread:
    """A pose source's life: ``start``, ``read`` (what arrived since the last call), ``stop``."""

    def __init__(self, label: str, log=None) -> None:
        self.label = label
        self._log_line = log or _log.warning
        self._last_line = ""
        self.stats = PoseStats()
        self._connected = False
        self.bad = BadInput(self.stats, label, self._log_line)
        self._queue: collections.deque[PoseSample] = collections.deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def connected(self) -> bool:
        return self._connected

    def log(self, line: str) -> None:
        """One line, not repeated while the same thing keeps happening (a server that keeps refusing)."""
        if line != self._last_line:
            self._last_line = line
            self._log_line(line)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"palpate-pose {self.label}", daemon=True)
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

    def _run(self) -> None:  # pragma: no cover - every source has its own
        raise NotImplementedError

    def _put(self, pose: PoseSample) -> None:
        why = absurd(pose.matrix, pose.jaw_angle_deg)
        if why is not None:
            self.bad(f"an absurd pose ({why})")
            return
        with self._lock:
            if len(self._queue) >= QUEUE_POSES:
                self._queue.popleft()
                self.stats.dropped += 1
            self._queue.append(pose)
            self.stats.poses += 1
