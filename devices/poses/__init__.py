"""Tool poses in (docs/igtl.md, "Tool pose in"): what a pose is, and the sources that deliver them.

``open_pose_source(spec)`` opens one, not started:

- ``igtl:HOST:PORT[/TRANSFORM][;jaw=SENSOR]``: TRANSFORM messages from an
  OpenIGTLink server (PLUS, a tracker), of that device name or all; the jaw angle
  from a SENSOR of that name (``JawAngle`` by default) (``devices.igtl.pose_client``);
- ``jsonl:PATH``: JSON lines from a named pipe or a growing file (``jsonl``);
- ``lsl:NAME``: a Lab Streaming Layer stream of poses (``lsl``).

Every source stamps its poses with ``time.monotonic()`` on arrival, the clock
frames carry, and counts and skips what is malformed or absurd (``sample.absurd``).
"""

from __future__ import annotations

from devices.errors import InvalidValueError
from devices.poses.sample import (
    POSE_SILENT_S,
    PoseSample,
    PoseSource,
    PoseStats,
    absurd,
    matrix_from_quaternion,
    quaternion_from_matrix,
)

POSE_KINDS = ("igtl:HOST:PORT[/TRANSFORM][;jaw=SENSOR]", "jsonl:PATH", "lsl:NAME")


def open_pose_source(spec: str, *, log=None) -> PoseSource:
    """The pose source ``spec`` names (not started); InvalidValueError naming what is wrong."""
    kind, sep, target = str(spec).partition(":")
    if kind == "igtl" and sep:
        from devices.igtl.pose_client import DEFAULT_JAW_SENSOR, IgtlPoseClient

        address, _, options = target.partition(";")
        jaw = DEFAULT_JAW_SENSOR
        if options:
            key, eq, value = options.partition("=")
            if key != "jaw" or not eq or not value:
                raise InvalidValueError(f"--pose {spec}: expected ;jaw=SENSOR after the address, got {options!r}")
            jaw = value
        hostport, _, name = address.partition("/")
        host, _, port = hostport.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InvalidValueError(f"--pose {spec}: expected igtl:HOST:PORT[/TRANSFORM] with a port 1..65535")
        return IgtlPoseClient(host, int(port), name=name or None, jaw_sensor=jaw, log=log)
    if kind == "jsonl" and sep and target:
        from devices.poses.jsonl import JsonLinesPoseSource

        return JsonLinesPoseSource(target, log=log)
    if kind == "lsl" and sep and target:
        from devices.poses.lsl import LslPoseSource

        return LslPoseSource(target, log=log)
    raise InvalidValueError(f"--pose {spec!r}: expected one of {', '.join(POSE_KINDS)}")


__all__ = ["POSE_KINDS", "POSE_SILENT_S", "PoseSample", "PoseSource", "PoseStats", "absurd",
           "matrix_from_quaternion", "open_pose_source", "quaternion_from_matrix"]
