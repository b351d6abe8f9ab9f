"""The jaw gap from the jaw's opening angle: what a pose source's jaw angle means to the pipeline.

The pipeline reads tissue thickness from one jaw gap per frame: the gap at the
face's centre, perpendicular to the sensor's face. A hinged jaw (the device
file's ``[jaw] hinge_mm``: the hinge's distance ``H`` behind the face's centre
along the jaw) whose jaws close flat on each other with the hinge's axis in
their closing plane opens, at an angle ``theta`` between the jaws' faces, to

    gap = H * tan(theta)

at the face's centre: the upper face is the plane through the hinge's axis at
``theta`` to the sensor's face, ``H`` from the axis along it. The gap grows
along the jaw as the distance from the hinge does (the wedge the simulator's
hinged contact and the pressure contrast's reference model). Parallel jaws
(no ``hinge_mm``) have no angle to read a gap from.
"""

from __future__ import annotations

import numpy as np

from devices.errors import InvalidValueError


def jaw_gap_from_angle_mm(angle_deg, hinge_mm: float | None):
    """The gap (mm) at the face's centre for jaw angles in degrees (NaN stays NaN)."""
    if hinge_mm is None:
        raise InvalidValueError("the device file has no [jaw] hinge_mm (its jaws close parallel): a jaw "
                                "angle gives no jaw gap; give the hinge's distance behind the face's centre")
    return float(hinge_mm) * np.tan(np.radians(np.asarray(angle_deg, dtype=np.float64)))
