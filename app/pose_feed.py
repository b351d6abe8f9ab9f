"""A session's pose source: its poses to the log, the newest pose, its silence, its jaw angle as the jaw gap.

Qt-free. The ``Session`` polls it once per poll (before it reads frames), hands
what arrived to its recording, and, when told to (``jaw_gap_from_pose``), gives
each frame the jaw gap the newest jaw angle at or before the frame's arrival
means through the device file's jaw (``feedback.jaw_angle``), in place of the
encoder's. A pose or an angle older than ``silent_s`` is no pose: the frames then
carry no gap (NaN) rather than a stale one, and the source is said to be silent
(``status``; a ``pose_source`` event in the log), until poses come again.
"""

from __future__ import annotations

import collections
import math
import time

import numpy as np

from devices.poses import POSE_SILENT_S, PoseSample, PoseSource
from feedback.jaw_angle import jaw_gap_from_angle_mm


class PoseFeed:
    """One pose source as the session uses it (module docstring)."""

    def __init__(self, source: PoseSource, *, hinge_mm: float | None = None, jaw_gap_from_pose: bool = False,
                 silent_s: float = POSE_SILENT_S) -> None:
        if jaw_gap_from_pose:
            jaw_gap_from_angle_mm(0.0, hinge_mm)  # a device without a hinge: one line now
        self.source = source
        self.label = source.label
        self.hinge_mm = hinge_mm
        self.jaw_gap_from_pose = jaw_gap_from_pose
        self.silent_s = float(silent_s)
        self.latest: PoseSample | None = None  # the newest pose with a matrix
        self._jaw: collections.deque[tuple[float, float]] = collections.deque(maxlen=4096)  # (host s, deg)
        self._last_arrival_s: float | None = None
        self._started_at_s = time.monotonic()
        self.silent = False
        self._changes: list[tuple[str, str]] = []  # (state, text) since the last call

    def start(self) -> None:
        self._started_at_s = time.monotonic()
        self.source.start()

    def stop(self) -> None:
        self.source.stop()

    def poll(self) -> list[PoseSample]:
        """What arrived since the last poll (valid poses only: the source skipped the absurd ones)."""
        poses = self.source.read()
        for p in poses:
            if p.matrix is not None:
                self.latest = p
            if math.isfinite(p.jaw_angle_deg):
                self._jaw.append((p.host_time_s, p.jaw_angle_deg))
        now = time.monotonic()
        if poses:
            if self.silent:
                gap = now - (self._last_arrival_s or self._started_at_s)
                self._changes.append(("streaming", f"tool pose: poses again after {gap:.1f} s from {self.label}"))
            self.silent = False
            self._last_arrival_s = poses[-1].host_time_s
        elif not self.silent and now - (self._last_arrival_s or self._started_at_s) >= self.silent_s:
            self.silent = True
            self._changes.append(("silent", self.status(now)))
        return poses

    def changes(self) -> list[tuple[str, str]]:
        """The source's silences and returns since the last call: (state, one line)."""
        out, self._changes = self._changes, []
        return out

    def status(self, now: float | None = None) -> str:
        """One line, its state first (the status bar cuts a long one): what the source delivers, or
        how long it has been silent and why."""
        now = time.monotonic() if now is None else now
        st = self.source.stats
        bad = f", {st.bad} skipped ({st.last_bad})" if st.bad else ""
        if self._last_arrival_s is None:
            why = "connected, nothing sent" if self.source.connected else "not connected"
            return f"tool pose: none in {now - self._started_at_s:.0f} s ({why}) from {self.label}{bad}"
        age = now - self._last_arrival_s
        if age >= self.silent_s:
            why = "" if self.source.connected else " (not connected)"
            return f"tool pose: silent, no pose for {age:.1f} s{why} from {self.label}{bad}"
        return f"tool pose: {st.poses} poses from {self.label}{bad}"

    def fresh_pose(self, now: float | None = None) -> PoseSample | None:
        """The newest pose, or None when it is older than ``silent_s`` (never a stale one)."""
        now = time.monotonic() if now is None else now
        p = self.latest
        return p if p is not None and now - p.host_time_s < self.silent_s else None

    def jaw_gap_mm(self, host_time_s: np.ndarray) -> np.ndarray:
        """Each frame's gap from the newest jaw angle at or before its arrival (NaN: none, or older
        than ``silent_s``)."""
        t = np.asarray(host_time_s, dtype=np.float64)
        if not self._jaw:
            return np.full(t.shape, np.nan)
        jt = np.fromiter((a for a, _ in self._jaw), np.float64, len(self._jaw))
        ja = np.fromiter((b for _, b in self._jaw), np.float64, len(self._jaw))
        i = np.searchsorted(jt, t, side="right") - 1
        ok = (i >= 0) & (t - jt[np.maximum(i, 0)] < self.silent_s)
        return np.where(ok, jaw_gap_from_angle_mm(ja[np.maximum(i, 0)], self.hinge_mm), np.nan)
