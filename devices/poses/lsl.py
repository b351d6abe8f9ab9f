"""Tool poses from a Lab Streaming Layer stream (a tracker's or a robot's outlet): ``lsl:NAME``.

The stream named NAME, of any type and numeric format, with one pose per sample,
laid out by its channel count (docs/igtl.md, "Tool pose in"):

- 7 (or 8): ``x_mm y_mm z_mm qx qy qz qw`` (position in mm, unit quaternion in
  ROS's order), then the jaw angle in degrees if there is an 8th;
- 12 (or 13): the transform's upper 3x4, row by row (translation in mm), then
  the jaw angle in degrees;
- 1: the jaw angle in degrees alone.

Each sample is stamped with ``time.monotonic()`` as it arrives (the clock frames
carry), its LSL time stamp on this host's LSL clock (the sender's plus LSL's
time correction) kept as ``sender_time_s``. A stream that is not there is looked
for again every second; one that goes away is reconnected to when it returns.
"""

from __future__ import annotations

import math
import time

import numpy as np

from devices.poses.base import PoseThread
from devices.poses.sample import PoseSample, matrix_from_quaternion

RESOLVE_S = 1.0
PULL_TIMEOUT_S = 0.25
LAYOUTS = {7: "quaternion", 8: "quaternion", 12: "matrix", 13: "matrix", 1: "jaw"}


def sample_pose(values: np.ndarray, now_s: float, stamp_s: float, name: str) -> PoseSample:
    """One sample as a pose (ValueError naming what is wrong: a quaternion that is not of unit length)."""
    n = len(values)
    layout = LAYOUTS[n]
    jaw = float(values[-1]) if n in (8, 13, 1) else math.nan
    if layout == "quaternion":
        matrix = matrix_from_quaternion(values[:3], values[3:7])
    elif layout == "matrix":
        matrix = np.vstack([np.asarray(values[:12], dtype=np.float64).reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
    else:
        matrix = None
    return PoseSample(now_s, name, matrix, stamp_s, jaw)


class LslPoseSource(PoseThread):
    """Reads poses from the LSL stream ``name`` on its own thread."""

    def __init__(self, name: str, *, log=None) -> None:
        super().__init__(f"lsl:{name}", log)
        self.name = name

    def _run(self) -> None:
        import pylsl
        from pylsl.util import LostError, TimeoutError

        first = True
        while not self._stop.is_set():
            found = pylsl.resolve_byprop("name", self.name, timeout=RESOLVE_S)
            if not found:
                if first:
                    self.log(f"pose source {self.label}: no LSL stream named {self.name!r}; looking "
                             f"again every {RESOLVE_S:g} s")
                first = False
                continue
            channels = found[0].channel_count()
            if channels not in LAYOUTS:
                self.log(f"pose source {self.label}: {channels} channels (expected 7 or 8: position and "
                         "quaternion, 12 or 13: a 3x4 matrix, 1: a jaw angle)")
                self._stop.wait(RESOLVE_S)
                continue
            if not first:
                self.stats.reconnects += 1
            first = False
            inlet = pylsl.StreamInlet(found[0], max_buflen=10, recover=False)
            try:
                offset = float(inlet.time_correction(timeout=2.0))
                inlet.open_stream(timeout=2.0)
                self._connected = True
                self._pull(inlet, offset, LostError)
            except (TimeoutError, LostError):
                pass
            finally:
                self._connected = False
                inlet.close_stream()
                del inlet

    def _pull(self, inlet, offset_s: float, lost) -> None:
        while not self._stop.is_set():
            try:
                samples, stamps = inlet.pull_chunk(timeout=PULL_TIMEOUT_S)
            except lost:
                self.log(f"pose source {self.label}: the LSL stream went away; waiting for it")
                return
            now = time.monotonic()
            for values, stamp in zip(samples, stamps, strict=True):
                try:
                    pose = sample_pose(np.asarray(values, dtype=np.float64), now, float(stamp) + offset_s,
                                       self.name)
                except ValueError as exc:
                    self.bad(f"an LSL sample that is no pose ({exc})")
                    continue
                self._put(pose)
