"""Tool poses as JSON lines from a file or a named pipe (a tracker's bridge, a ROS node, a script).

``jsonl:PATH``: one JSON object a line (docs/igtl.md, "Tool pose in"), either
``"matrix"`` (4x4 or its upper 3x4, translation in mm) or ``"position_mm"`` and
``"quaternion_xyzw"``, and/or ``"jaw_angle_deg"`` (or ``"jaw_angle_rad"``);
optional ``"name"`` (default ``tool``) and ``"t"`` (the sender's time, s). Each
line is stamped with ``time.monotonic()`` as it is read. A named pipe (FIFO) is
read as the writer writes (and waited for again when it closes); a regular file
is followed from its end, as ``tail -f`` does: lines already in it are old poses.
A line that is not such an object is counted and skipped.
"""

from __future__ import annotations

import json
import math
import os
import select
import stat
import time

import numpy as np

from devices.errors import InvalidValueError
from devices.poses.base import PoseThread
from devices.poses.sample import PoseSample, matrix_from_quaternion

MAX_LINE_BYTES = 1 << 16
FILE_POLL_S = 0.005  # a regular file has no readiness to wait on: look again this often
PIPE_WAIT_S = 0.25


def parse_line(line: str, now_s: float) -> PoseSample:
    """One line as a pose; ValueError naming what is wrong with it."""
    try:
        obj = json.loads(line)
    except ValueError as exc:
        raise ValueError(f"a line that is not JSON ({exc.args[0] if exc.args else exc})") from None
    if not isinstance(obj, dict):
        raise ValueError("a JSON line that is not an object")
    matrix = None
    try:
        if "matrix" in obj:
            m = np.asarray(obj["matrix"], dtype=np.float64)
            if m.shape == (3, 4):
                m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
            if m.shape != (4, 4):
                raise ValueError(f"matrix of shape {m.shape}, expected 4x4 or 3x4")
            matrix = m
        elif "position_mm" in obj or "quaternion_xyzw" in obj:
            p, q = np.asarray(obj["position_mm"], float), np.asarray(obj["quaternion_xyzw"], float)
            if p.shape != (3,) or q.shape != (4,):
                raise ValueError("position_mm is 3 numbers and quaternion_xyzw 4")
            matrix = matrix_from_quaternion(p, q)
        jaw = math.nan
        if "jaw_angle_deg" in obj:
            jaw = float(obj["jaw_angle_deg"])
        elif "jaw_angle_rad" in obj:
            jaw = math.degrees(float(obj["jaw_angle_rad"]))
        sender = float(obj.get("t", math.nan))
    except KeyError as exc:
        raise ValueError(f"a pose line without {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"a pose line with a bad value ({exc})") from None
    if matrix is None and math.isnan(jaw):
        raise ValueError("a JSON line with neither a pose (matrix, or position_mm and quaternion_xyzw) "
                         "nor a jaw angle")
    name = obj.get("name", "tool")
    return PoseSample(now_s, str(name), matrix, sender, jaw)


class JsonLinesPoseSource(PoseThread):
    """Reads poses from ``path`` (a FIFO or a growing file) on its own thread."""

    def __init__(self, path: str, *, log=None) -> None:
        super().__init__(f"jsonl:{path}", log)
        self.path = path
        try:
            mode = os.stat(path).st_mode
        except OSError as exc:
            raise InvalidValueError(f"--pose jsonl:{path}: {exc.strerror or exc}") from None
        if not (stat.S_ISFIFO(mode) or stat.S_ISREG(mode)):
            raise InvalidValueError(f"--pose jsonl:{path}: not a file or a named pipe")
        self.fifo = stat.S_ISFIFO(mode)
        # a file's lines so far are old poses: follow it from here on
        self._start_at = 0 if self.fifo else os.stat(path).st_size

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
            except OSError as exc:
                self.log(f"pose source {self.label}: {exc.strerror or exc}; trying again every 1 s")
                self._stop.wait(1.0)
                continue
            try:
                if not self.fifo:
                    os.lseek(fd, self._start_at, os.SEEK_SET)
                self._read_from(fd)
            finally:
                os.close(fd)

    def _read_from(self, fd: int) -> None:
        pending = b""
        while not self._stop.is_set():
            if self.fifo:
                ready, _, _ = select.select([fd], [], [], PIPE_WAIT_S)
                if not ready:
                    continue
            try:
                data = os.read(fd, 1 << 16)
            except BlockingIOError:
                continue
            except OSError as exc:
                self.log(f"pose source {self.label}: {exc.strerror or exc}")
                return
            if not data:
                self._connected = False
                if self.fifo:  # the writer closed: wait for the next one without spinning
                    self._stop.wait(PIPE_WAIT_S)
                    return
                self._stop.wait(FILE_POLL_S)
                continue
            self._connected = True
            now = time.monotonic()
            *lines, pending = (pending + data).split(b"\n")
            if len(pending) > MAX_LINE_BYTES:
                self.bad(f"a line longer than {MAX_LINE_BYTES} bytes")
                pending = b""
            for raw in lines:
                if not raw.strip():
                    continue
                try:
                    pose = parse_line(raw.decode("utf-8"), now)
                except (UnicodeDecodeError, ValueError) as exc:
                    self.bad(str(exc) if isinstance(exc, ValueError) and not isinstance(
                        exc, UnicodeDecodeError) else "a line that is not UTF-8")
                    continue
                self._put(pose)
