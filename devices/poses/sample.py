"""What a tool pose is, what an absurd one is, and what every pose source counts.

A ``PoseSample`` is one reading of a tracker: the 4 x 4 homogeneous transform of
the tool (translation in mm) in its reference's frame, the jaw's opening angle
where the source gives it, or both, stamped with ``host_time_s``: the
``time.monotonic()`` of its arrival, the clock every frame carries, so poses and
frames share one clock. ``absurd`` says, in a few words, why a pose cannot be a
rigid placement of a tool (not finite, not a rotation, a reflection, a jaw angle
outside 0..90 degrees): such a pose is counted and skipped, never recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

ORTHONORMAL_TOLERANCE = 1e-3  # |R^T R - I| per element: float32 TRANSFORMs are within 1e-6
MAX_TRANSLATION_MM = 1e5  # 100 m from the reference: not a tool in an operating room
MAX_JAW_ANGLE_DEG = 90.0
POSE_SILENT_S = 1.0  # a source that has sent no pose for this long is said to be silent
MAX_ERROR_LINES = 5  # one line for each of the first few bad inputs of a kind; the rest only counted


@dataclass(frozen=True)
class PoseSample:
    """One pose: ``matrix`` (4x4, mm; None: this sample gives only the jaw angle) of ``name`` (the
    tracker's name of the transform, e.g. ToolToReference), arrived at ``host_time_s``
    (``time.monotonic()``); ``sender_time_s`` the sender's own time stamp (NaN if none),
    ``jaw_angle_deg`` the angle between the jaws (NaN if the source gives none)."""

    host_time_s: float
    name: str
    matrix: np.ndarray | None
    sender_time_s: float = math.nan
    jaw_angle_deg: float = math.nan


@dataclass
class PoseStats:
    """What a pose source has delivered and refused (``bad``: malformed or absurd, skipped)."""

    poses: int = 0
    bad: int = 0
    other_messages: int = 0  # messages of another kind or name (not poses of this source)
    dropped: int = 0  # beyond the hand-over queue
    reconnects: int = 0
    last_bad: str = ""  # why the newest bad input was refused


class PoseSource(Protocol):
    """What a session needs of a pose source (``open_pose_source``)."""

    label: str  # the spec it was opened with, e.g. igtl:127.0.0.1:18944/ToolToReference
    stats: PoseStats

    @property
    def connected(self) -> bool: ...

    def start(self) -> None: ...

    def read(self) -> list[PoseSample]: ...

    def stop(self) -> None: ...


def absurd(matrix: np.ndarray | None, jaw_angle_deg: float = math.nan) -> str | None:
    """Why this pose cannot be a tool's (a few words), or None when it can."""
    if matrix is not None:
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            return f"a pose matrix is 4x4, got {'x'.join(map(str, m.shape))}"
        if not np.isfinite(m).all():
            return "a value that is not finite"
        if np.abs(m[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-6:
            return f"last row {m[3].tolist()} is not [0, 0, 0, 1]"
        r = m[:3, :3]
        err = float(np.abs(r.T @ r - np.eye(3)).max())
        if err > ORTHONORMAL_TOLERANCE:
            return f"rotation not orthonormal (|R'R - I| = {err:.3g})"
        if np.linalg.det(r) < 0:
            return "rotation is a reflection (determinant -1)"
        if np.abs(m[:3, 3]).max() > MAX_TRANSLATION_MM:
            return f"translation {np.abs(m[:3, 3]).max():.3g} mm from the reference"
    if not (math.isnan(jaw_angle_deg) or 0.0 <= jaw_angle_deg < MAX_JAW_ANGLE_DEG):
        return f"jaw angle {jaw_angle_deg!r} deg outside 0..{MAX_JAW_ANGLE_DEG:g}"
    return None


def matrix_from_quaternion(position_mm, quaternion_xyzw) -> np.ndarray:
    """The 4x4 transform of a position (mm) and a unit quaternion (x, y, z, w: ROS's order);
    ValueError for one that is not of unit length (within 1e-3)."""
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not abs(norm - 1.0) <= 1e-3:
        raise ValueError(f"quaternion of length {norm:.6g}, not 1")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [float(v) for v in position_mm]
    return m


def quaternion_from_matrix(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation matrix's upper 3x3 (Shepperd's method)."""
    r = np.asarray(matrix, dtype=np.float64)[:3, :3]
    t = float(np.trace(r))
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        q = (*v, (r[k, j] - r[j, k]) / s)
    if q[3] < 0:
        q = tuple(-c for c in q)
    return tuple(float(c) for c in q)


@dataclass
class BadInput:
    """Counts refused inputs on ``stats`` and says the first few in one line each."""

    stats: PoseStats
    label: str
    say: object  # callable(str)
    _said: int = field(default=0)

    def __call__(self, why: str) -> None:
        self.stats.bad += 1
        self.stats.last_bad = why
        if self._said < MAX_ERROR_LINES:
            self._said += 1
            more = "; further ones only counted" if self._said == MAX_ERROR_LINES else ""
            self.say(f"pose source {self.label}: skipped {why}{more}")
