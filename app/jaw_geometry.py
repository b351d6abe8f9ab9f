"""VTK geometry of the grasper jaw: the taxels' proportions, the instrument body, 2D rectangles.

The taxel array itself is ``app.jaw_taxels``.
"""

from __future__ import annotations

import math

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkFiltersSources import vtkCubeSource, vtkCylinderSource
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkActor2D,
    vtkCoordinate,
    vtkPolyDataMapper,
    vtkPolyDataMapper2D,
)

SEGMENTS = 14
RING_OUTER = 0.46     # ring outer radius / pitch
RIGID_RADIUS = 0.20   # rigid cylinder radius / pitch (drawn larger than A = 11.6 implies, to be seen)
RING_HEIGHT = 0.10    # ring top above the jaw face / pitch
MAX_PROTRUSION = 0.45  # drawn protrusion at tooth_protrusion = 1 / pitch


def cell_array(connectivity: np.ndarray, size: int) -> vtkCellArray:
    cells = vtkCellArray()
    n = connectivity.size // size
    offsets = numpy_support.numpy_to_vtkIdTypeArray(np.arange(0, (n + 1) * size, size, dtype=np.int64), deep=True)
    conn = numpy_support.numpy_to_vtkIdTypeArray(connectivity.astype(np.int64).ravel(), deep=True)
    cells.SetData(offsets, conn)
    return cells


def viewport_rect(x0: float, y0: float, x1: float, y1: float) -> vtkActor2D:
    """A filled rectangle in normalised viewport coordinates (0..1), as a 2D actor."""
    quad = vtkPolyData()
    pts = vtkPoints()
    for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        pts.InsertNextPoint(x, y, 0)
    quad.SetPoints(pts)
    quad.SetPolys(cell_array(np.array([[0, 1, 2, 3]]), 4))
    coord = vtkCoordinate()
    coord.SetCoordinateSystemToNormalizedViewport()
    mapper = vtkPolyDataMapper2D()
    mapper.SetInputData(quad)
    mapper.SetTransformCoordinate(coord)
    actor = vtkActor2D()
    actor.SetMapper(mapper)
    return actor


OPEN_ANGLE_DEG = 62.0  # the upper jaw when nothing is grasped


def upper_jaw_lift_mm(gap_mm: float, pitch_mm: float) -> float | None:
    """How far to lift the closed upper jaw (parallel to the face) so that its face is ``gap_mm`` above the
    sensor's; None: no gap (nothing grasped), the jaw is drawn open."""
    if not math.isfinite(gap_mm):
        return None
    closed_gap = 0.2 * 2.0 * pitch_mm + 0.6 * pitch_mm  # the upper jaw's face above the sensor's, unlifted
    return max(gap_mm - closed_gap, 0.0)


def instrument_actors(rows: int, cols: int, pitch_mm: float) -> tuple[list[vtkActor], vtkActor]:
    """The metal parts around a rows x cols array: lower jaw, nose, hinge, opened upper jaw, shaft.

    Returns every actor (not pickable) and the upper jaw alone (hidden from above).
    """
    p = pitch_mm
    length = rows * p + 2.5 * p
    width = cols * p + 1.0 * p
    thick = 2.0 * p
    metal = (0.40, 0.42, 0.47)  # darker than every flag colour, so white and grey taxels stand out
    # lower jaw body under the sensor face (top face at z = 0)
    lower = box_actor(length, width, thick, (0.4 * p, 0, -thick / 2), metal)
    # distal tip: a rounded nose
    nose = vtkCylinderSource()
    nose.SetRadius(width / 2)
    nose.SetHeight(thick)
    nose.SetResolution(40)
    nose_actor = solid_actor(nose, metal)
    nose_actor.RotateX(90)
    nose_actor.SetPosition(-length / 2 + 0.4 * p, 0, -thick / 2)
    nose_actor.SetScale(0.35, 1, 1)
    # hinge at the proximal end
    hinge = vtkCylinderSource()
    hinge.SetRadius(thick * 0.8)
    hinge.SetHeight(width * 1.05)
    hinge.SetResolution(40)
    hinge_actor = solid_actor(hinge, (0.55, 0.57, 0.6))
    hx = length / 2 + 0.4 * p
    hinge_actor.SetPosition(hx, 0, 0.2 * thick)
    # upper jaw, opened about the hinge
    upper = box_actor(length, width, thick, (0, 0, 0), metal)
    upper.SetOrigin(length / 2, 0, -thick / 2)
    upper.SetPosition(hx - length / 2, 0, 0.2 * thick + thick / 2 + 0.6 * p)
    upper.RotateY(OPEN_ANGLE_DEG)  # opened wide and opaque: translucency costs an extra pass per frame
    # shaft
    shaft = vtkCylinderSource()
    shaft.SetRadius(width * 0.42)
    shaft.SetHeight(length * 0.45)
    shaft.SetResolution(40)
    shaft_actor = solid_actor(shaft, (0.35, 0.37, 0.42))
    shaft_actor.RotateZ(90)
    shaft_actor.SetPosition(hx + length * 0.225 + thick * 0.6, 0, 0.1 * thick)
    actors = [lower, nose_actor, hinge_actor, upper, shaft_actor]
    for a in actors:
        a.PickableOff()
    return actors, upper


def box_actor(lx, ly, lz, centre, rgb) -> vtkActor:
    src = vtkCubeSource()
    src.SetXLength(lx)
    src.SetYLength(ly)
    src.SetZLength(lz)
    src.SetCenter(*centre)
    return solid_actor(src, rgb)


def solid_actor(src, rgb) -> vtkActor:
    """An actor of a VTK source in one colour, a little shiny (metal parts, the selection ring)."""
    m = vtkPolyDataMapper()
    m.SetInputConnection(src.GetOutputPort())
    a = vtkActor()
    a.SetMapper(m)
    a.GetProperty().SetColor(*rgb)
    a.GetProperty().SetSpecular(0.3)
    a.GetProperty().SetSpecularPower(20)
    return a
