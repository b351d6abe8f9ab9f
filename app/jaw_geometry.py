"""VTK geometry of the grasper jaw: the taxel array's rings and cylinders, the instrument body.

Built once per array shape; a new map only rewrites cell colours and the
cylinders' top points in place (``TaxelGeometry.set_colours``, ``set_protrusion``).
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints, vtkUnsignedCharArray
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


def _disc(n: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.cos(a), np.sin(a)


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


class TaxelGeometry:
    """Rings and cylinders for a rows x cols array at ``pitch_mm``, as two polydata.

    Rows run along the jaw (x), columns across it (y); taxel (r, c) sits at
    x = (r - (rows-1)/2) * pitch, y = (c - (cols-1)/2) * pitch on the face (z = 0).
    """

    def __init__(self, rows: int, cols: int, pitch_mm: float) -> None:
        self.rows, self.cols, self.pitch = rows, cols, float(pitch_mm)
        n = rows * cols
        p = self.pitch
        r_idx, c_idx = np.divmod(np.arange(n), cols)
        self.centres = np.stack([(r_idx - (rows - 1) / 2) * p, (c_idx - (cols - 1) / 2) * p], axis=1)
        cx, sy = _disc(SEGMENTS)
        s = SEGMENTS
        ring_z = RING_HEIGHT * p
        # rings: inner and outer circle at ring_z; one quad per segment
        inner = RIGID_RADIUS * p * np.stack([cx, sy], 1)
        outer = RING_OUTER * p * np.stack([cx, sy], 1)
        ring_xy = self.centres[:, None, :] + np.concatenate([inner, outer])[None]  # (n, 2s, 2)
        ring_pts = np.concatenate([ring_xy, np.full((n, 2 * s, 1), ring_z)], axis=2).reshape(-1, 3)
        k = np.arange(s)
        quad = np.stack([k, (k + 1) % s, s + (k + 1) % s, s + k], axis=1)  # (s, 4)
        ring_conn = (quad[None] + (np.arange(n) * 2 * s)[:, None, None]).reshape(-1, 4)
        self.ring_cell_taxel = np.repeat(np.arange(n), s)
        self.ring = self._polydata(ring_pts, ring_conn, 4)
        # cylinders: bottom circle at 0, top circle at ring_z + protrusion; sides and a top cap
        circ = self.centres[:, None, :] + inner[None]
        bottom = np.concatenate([circ, np.zeros((n, s, 1))], axis=2)
        top = np.concatenate([circ, np.full((n, s, 1), ring_z)], axis=2)
        cyl_pts = np.concatenate([bottom, top], axis=1).reshape(-1, 3)
        side = (quad[None] + (np.arange(n) * 2 * s)[:, None, None]).reshape(-1, 4)
        # top cap as a fan of triangles around a centre point appended after all circle points
        centre_ids = n * 2 * s + np.arange(n)
        cap_pts = np.concatenate([self.centres, np.full((n, 1), ring_z)], axis=1)
        self._cyl_points = np.ascontiguousarray(np.concatenate([cyl_pts, cap_pts]))
        tri = np.stack([np.broadcast_to(centre_ids[:, None], (n, s)),
                        s + k[None] + (np.arange(n) * 2 * s)[:, None],
                        s + ((k + 1) % s)[None] + (np.arange(n) * 2 * s)[:, None]], axis=2).reshape(-1, 3)
        self.cylinder = vtkPolyData()
        vpts = vtkPoints()
        self._cyl_vtk = numpy_support.numpy_to_vtk(self._cyl_points, deep=False)
        vpts.SetData(self._cyl_vtk)
        self.cylinder.SetPoints(vpts)
        polys = vtkCellArray()
        # sides (quads) then caps (triangles) in one cell array with explicit offsets
        conn = np.concatenate([side.ravel(), tri.ravel()]).astype(np.int64)
        offsets = np.concatenate([np.arange(0, side.size + 1, 4), side.size + np.arange(3, tri.size + 1, 3)]).astype(np.int64)
        polys.SetData(numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=True),
                      numpy_support.numpy_to_vtkIdTypeArray(conn, deep=True))
        self.cylinder.SetPolys(polys)
        self.cyl_cell_taxel = np.concatenate([np.repeat(np.arange(n), s), np.repeat(np.arange(n), s)])
        # which cylinder points move with protrusion: the top circle and the cap centre
        top_mask = np.zeros((n, 2 * s), bool)
        top_mask[:, s:] = True
        self._top_ids = np.concatenate([np.flatnonzero(top_mask.ravel()), centre_ids])
        self._top_taxel = np.concatenate([np.repeat(np.arange(n), s), np.arange(n)])
        self._top_base_z = ring_z
        self.ring_rgb = np.zeros((self.ring.GetNumberOfCells(), 3), np.uint8)
        self.cyl_rgb = np.zeros((self.cylinder.GetNumberOfCells(), 3), np.uint8)
        self._ring_colours = self._attach_colours(self.ring, self.ring_rgb)
        self._cyl_colours = self._attach_colours(self.cylinder, self.cyl_rgb)

    @staticmethod
    def _polydata(points: np.ndarray, conn: np.ndarray, size: int) -> vtkPolyData:
        pd = vtkPolyData()
        vpts = vtkPoints()
        vpts.SetData(numpy_support.numpy_to_vtk(np.ascontiguousarray(points), deep=True))
        pd.SetPoints(vpts)
        pd.SetPolys(cell_array(conn, size))
        return pd

    @staticmethod
    def _attach_colours(pd: vtkPolyData, rgb: np.ndarray) -> vtkUnsignedCharArray:
        arr = numpy_support.numpy_to_vtk(rgb, deep=False, array_type=numpy_support.get_vtk_array_type(np.uint8))
        arr.SetName("colour")
        pd.GetCellData().SetScalars(arr)
        return arr

    def set_colours(self, taxel_rgb: np.ndarray) -> None:
        """Per-taxel uint8 RGB (n, 3): rigid tops get the colour, rings a lighter tint of it."""
        self.cyl_rgb[:] = taxel_rgb[self.cyl_cell_taxel]
        ring = taxel_rgb.astype(np.uint16) * 3 // 4 + 64
        self.ring_rgb[:] = ring.astype(np.uint8)[self.ring_cell_taxel]
        self._ring_colours.Modified()
        self._cyl_colours.Modified()

    def set_protrusion(self, protrusion: np.ndarray) -> None:
        """Lift each rigid cylinder's top by its relative protrusion (0..1) times MAX_PROTRUSION pitches."""
        lift = np.clip(np.nan_to_num(np.asarray(protrusion, float).ravel(), nan=0.0), 0.0, 1.0)
        self._cyl_points[self._top_ids, 2] = self._top_base_z + MAX_PROTRUSION * self.pitch * lift[self._top_taxel]
        self._cyl_vtk.Modified()
        self.cylinder.GetPoints().Modified()

    def taxel_of_cell(self, which: str, cell_id: int) -> tuple[int, int]:
        t = (self.ring_cell_taxel if which == "ring" else self.cyl_cell_taxel)[cell_id]
        return divmod(int(t), self.cols)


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
    upper.RotateY(62)  # opened wide and opaque: translucency costs an extra pass per frame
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
