"""Tool poses in a log: the ``/palpate/poses`` channel, its messages, and the track read back.

A log of a session with a pose source (``record --pose``, the window's "Tool
pose" setting) has a third channel, ``/palpate/poses`` (message encoding
``json``, schema ``palpate/Pose``, channel metadata ``source``: the pose source's
spec), one message per pose at its place on the frames' timeline: its arrival
time (``time.monotonic()``, the clock of the frames' ``host_time_s``) moved onto
the timeline by the newest frame's arrival (docs/recording.md, "Tool poses").
Logs written before it have no such channel and read as having no poses.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

POSES_TOPIC = "/palpate/poses"
POSE_SCHEMA_NAME = "palpate/Pose"
POSES_CHANNEL_ID = 3  # the id Palpate's writer gives it (after frames and events): a lost channel record's
POSE_SCHEMA = json.dumps({
    "title": POSE_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "time_s": {"type": "number", "description": "seconds since the first frame (the frames' timeline)"},
        "host_time_s": {"type": "number", "description": "arrival, time.monotonic() of the recording host"},
        "name": {"type": "string", "description": "the tracker's name of the transform (ToolToReference)"},
        "matrix": {"type": ["array", "null"], "description": "4x4 row-major, translation in mm; null: "
                   "this message gives only the jaw angle"},
        "jaw_angle_deg": {"type": ["number", "null"], "description": "the angle between the jaws"},
        "sender_time_s": {"type": ["number", "null"], "description": "the sender's own time stamp"},
        "source": {"type": "string", "description": "the pose source's spec"},
    },
    "required": ["time_s", "host_time_s", "name", "matrix"],
})


def pose_bytes(pose, time_s: float, source: str) -> bytes:
    """One pose message (strict JSON: a value that is not finite is null)."""
    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    payload = {"time_s": time_s, "host_time_s": float(pose.host_time_s), "name": pose.name,
               "matrix": None if pose.matrix is None else np.asarray(pose.matrix, float).tolist(),
               "jaw_angle_deg": num(pose.jaw_angle_deg), "sender_time_s": num(pose.sender_time_s),
               "source": source}
    return json.dumps(payload, allow_nan=False).encode()


def is_pose_message(data: bytes | memoryview) -> bool:
    """True for the bytes of a pose message (a channel record lost with a damaged chunk)."""
    try:
        obj = json.loads(bytes(data))
    except (UnicodeDecodeError, ValueError):
        return False
    return isinstance(obj, dict) and "matrix" in obj and "host_time_s" in obj and "kind" not in obj


@dataclass(frozen=True)
class PoseRecord:
    """One pose read back: ``time_s`` on the log's timeline, the rest as recorded."""

    time_s: float
    host_time_s: float
    name: str
    matrix: np.ndarray | None
    jaw_angle_deg: float
    sender_time_s: float
    source: str


def decode_pose(data: bytes | memoryview) -> PoseRecord | None:
    """A pose message read back; None if it is not one (a damaged or foreign message)."""
    try:
        obj = json.loads(bytes(data))
        m = obj["matrix"]
        matrix = None if m is None else np.asarray(m, dtype=np.float64)
        if matrix is not None and matrix.shape != (4, 4):
            return None

        def num(key: str) -> float:
            v = obj.get(key)
            return math.nan if v is None else float(v)

        return PoseRecord(float(obj["time_s"]), float(obj["host_time_s"]), str(obj.get("name", "")),
                          matrix, num("jaw_angle_deg"), num("sender_time_s"), str(obj.get("source", "")))
    except (UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None


class PoseTrack:
    """A log's poses in time order, with the lookup of the pose nearest a time."""

    def __init__(self, records: list[PoseRecord]) -> None:
        self.records = sorted(records, key=lambda r: r.time_s)
        with_pose = [r for r in self.records if r.matrix is not None]
        self._pose_t = np.array([r.time_s for r in with_pose], dtype=np.float64)
        self._with_pose = with_pose
        jaw = [r for r in self.records if math.isfinite(r.jaw_angle_deg)]
        self.jaw_time_s = np.array([r.time_s for r in jaw], dtype=np.float64)
        self.jaw_angle_deg = np.array([r.jaw_angle_deg for r in jaw], dtype=np.float64)

    def __len__(self) -> int:
        return len(self.records)

    @property
    def sources(self) -> list[str]:
        return list(dict.fromkeys(r.source for r in self.records))

    @property
    def names(self) -> list[str]:
        return list(dict.fromkeys(r.name for r in self._with_pose))

    def nearest(self, time_s: float, tolerance_s: float) -> tuple[PoseRecord, float] | None:
        """The pose nearest ``time_s`` and how far from it (s, signed: pose minus time), or None when
        the nearest is more than ``tolerance_s`` away (or there is none)."""
        t = self._pose_t
        if not t.size or not math.isfinite(time_s):
            return None
        i = int(np.searchsorted(t, time_s))
        best = min((j for j in (i - 1, i) if 0 <= j < t.size), key=lambda j: abs(t[j] - time_s))
        dt = float(t[best] - time_s)
        return (self._with_pose[best], dt) if abs(dt) <= tolerance_s else None
