"""Each reading of a log with the tool's pose it was taken at (``analyze --json``'s ``poses``).

A reading is a pipeline window in which at least one taxel gave a fresh reading
(a modulus in or beyond the calibrated range; a force-only sensor: a window with
the jaw in contact), at its ``t_s`` (its newest frame, s from the first frame).
Its pose is the recorded pose nearest that time, if one lies within
``POSE_TOLERANCE_S``; otherwise null. Nearest, not interpolated: a recorded pose
is what the tracker measured, an interpolated one a pose no one measured (and a
rotation needs a spherical interpolation to stay one); at a tracker's 20 Hz or
more the nearest is at most 25 ms away, while the jaw holds tissue and the tool
barely moves. The tolerance, 0.1 s, lets two samples of a 20 Hz tracker be
missing; further away the tool is not known to be where it was.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from devices.log.poses import PoseTrack

POSE_TOLERANCE_S = 0.1


def pose_at(track: PoseTrack, t_s: float | None, tolerance_s: float = POSE_TOLERANCE_S) -> dict | None:
    """The recorded pose nearest ``t_s`` as JSON (``t_s``, ``dt_s`` pose minus reading, ``name``,
    ``matrix`` 4x4 row-major in mm, ``position_mm``), or None when none lies within the tolerance."""
    hit = track.nearest(float("nan") if t_s is None else float(t_s), tolerance_s)
    if hit is None:
        return None
    rec, dt = hit
    return {"t_s": rec.time_s, "dt_s": round(dt, 9), "name": rec.name, "matrix": rec.matrix.tolist(),
            "position_mm": rec.matrix[:3, 3].tolist()}


def poses_section(track: PoseTrack, windows: list[tuple[float, int, float]], result: dict[str, Any]) -> dict:
    """``analyze --json``'s ``poses``: the track's sources, and every reading window
    ``(t_s, taxels read, grasp force N)`` with its pose; also puts a ``pose`` on each alert edge and
    on the largest grasp (``result`` is changed in place)."""
    for a in result["alerts"]:
        a["pose"] = pose_at(track, a.get("t_s"))
    at = result["force"]["at_max_grasp"]
    at["pose"] = pose_at(track, at.get("t_s"))
    readings = [{"t_s": t, "taxels_read": n, "grasp_force_n": f if np.isfinite(f) else None,
                 "pose": pose_at(track, t)} for t, n, f in windows if n > 0]
    return {"sources": track.sources, "names": track.names, "count": sum(r.matrix is not None for r in track.records),
            "tolerance_s": POSE_TOLERANCE_S, "match": "nearest",
            "readings_with_pose": sum(r["pose"] is not None for r in readings), "readings": readings}
