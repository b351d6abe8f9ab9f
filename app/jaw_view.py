"""The 3D grasper jaw: upper and lower jaw, the taxel array on the lower jaw's face.

Each taxel is its rigid cylinder inside a compliant ring, coloured by softness
class or by modulus (log scale). Geometry is built once per array shape; a new
map only rewrites cell colours and the cylinders' top points in place, and the
window renders once per GUI tick. Nothing here runs off the GUI thread, and
nothing renders after ``close()``.
"""

from __future__ import annotations

import math
import os
import weakref

import numpy as np
import shiboken6
import vtkmodules.qt
import vtkmodules.vtkRenderingFreeType  # noqa: F401  (text)
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL back end)
from PySide6 import QtCore, QtWidgets
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkLookupTable, vtkPoints, vtkUnsignedCharArray
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkFiltersSources import vtkCubeSource, vtkCylinderSource
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkActor2D,
    vtkCellPicker,
    vtkCoordinate,
    vtkPolyDataMapper,
    vtkPolyDataMapper2D,
    vtkRenderer,
    vtkRenderWindow,
    vtkTextActor,
    vtkWindowToImageFilter,
)

from app.palette import (
    FLAG_RGB,
    MODULUS_RANGE_KPA,
    NO_DATA_RGB,
    colour_index,
    no_data_index,
    taxel_table,
    viridis,
)
from feedback.types import Flag, TactileMap

vtkmodules.qt.PyQtImpl = "PySide6"
from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor  # noqa: E402

SEGMENTS = 14
RING_OUTER = 0.46     # ring outer radius / pitch
RIGID_RADIUS = 0.20   # rigid cylinder radius / pitch (drawn larger than A = 11.6 implies, to be seen)
RING_HEIGHT = 0.10    # ring top above the jaw face / pitch
MAX_PROTRUSION = 0.45  # drawn protrusion at tooth_protrusion = 1 / pitch
LEGEND_X = 0.74  # the legend's renderer takes the right of the view from here
COLOUR_MODES = ("class", "modulus")


def _offscreen() -> bool:
    return os.environ.get("QT_QPA_PLATFORM", "") == "offscreen"


def make_render_window() -> vtkRenderWindow | None:
    """The HEADLESS.md variant for Qt's offscreen platform; None means QVTK's own."""
    if not _offscreen():
        return None
    rw = vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetWindowInfo = lambda *_: None  # QVTK would pass Qt's fake winId and break EGL
    return rw


def _disc(n: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.cos(a), np.sin(a)


def _cell_array(connectivity: np.ndarray, size: int) -> vtkCellArray:
    cells = vtkCellArray()
    n = connectivity.size // size
    offsets = numpy_support.numpy_to_vtkIdTypeArray(np.arange(0, (n + 1) * size, size, dtype=np.int64), deep=True)
    conn = numpy_support.numpy_to_vtkIdTypeArray(connectivity.astype(np.int64).ravel(), deep=True)
    cells.SetData(offsets, conn)
    return cells


def _viewport_rect(x0: float, y0: float, x1: float, y1: float) -> vtkActor2D:
    """A filled rectangle in normalised viewport coordinates (0..1), as a 2D actor."""
    quad = vtkPolyData()
    pts = vtkPoints()
    for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        pts.InsertNextPoint(x, y, 0)
    quad.SetPoints(pts)
    quad.SetPolys(_cell_array(np.array([[0, 1, 2, 3]]), 4))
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
        pd.SetPolys(_cell_array(conn, size))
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


class JawView(QtWidgets.QWidget):
    """VTK grasper jaw in a Qt widget. ``show_map`` stages data; ``render`` draws it once."""

    taxelPicked = QtCore.Signal(int, int)
    live_views: weakref.WeakSet = weakref.WeakSet()  # for the tests' leak check
    renders = 0  # total Render() calls, for the tests' no-render-after-close check

    def __init__(self, parent=None, class_names: list[str] | None = None,
                 class_ranges: list[str] | None = None) -> None:
        super().__init__(parent)
        self.class_names = list(class_names or ["soft", "medium", "hard"])
        self.class_ranges = list(class_ranges or [""] * len(self.class_names))
        self.colour_mode = "class"
        self._closed = False
        self._geometry: TaxelGeometry | None = None
        self._map: TactileMap | None = None
        self._dirty = True
        self._no_data_reason = "waiting for data"
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self._rw = make_render_window()
        self.vtk_widget = QVTKRenderWindowInteractor(self, rw=self._rw) if self._rw is not None \
            else QVTKRenderWindowInteractor(self)
        layout.addWidget(self.vtk_widget)
        self.render_window = self.vtk_widget.GetRenderWindow()
        self.renderer = vtkRenderer()
        # three renderers: the 3D scene (left), the legend (right, never over the jaw) and an
        # overlay layer over both for "no data"
        self.renderer.SetViewport(0.0, 0.0, LEGEND_X, 1.0)
        self.legend_renderer = vtkRenderer()
        self.legend_renderer.SetViewport(LEGEND_X, 0.0, 1.0, 1.0)
        self.legend_renderer.InteractiveOff()
        for r in (self.renderer, self.legend_renderer):
            r.SetBackground(0.17, 0.18, 0.22)  # flat: a gradient costs ~1/3 of a frame on llvmpipe
        self.overlay = vtkRenderer()
        self.overlay.SetLayer(1)
        self.overlay.InteractiveOff()
        self.render_window.SetNumberOfLayers(2)
        self.render_window.AddRenderer(self.renderer)
        self.render_window.AddRenderer(self.legend_renderer)
        self.render_window.AddRenderer(self.overlay)
        self.interactor = self.render_window.GetInteractor()
        self._style = vtkInteractorStyleTrackballCamera()
        self.interactor.SetInteractorStyle(self._style)
        self._picker = vtkCellPicker()
        self._picker.SetTolerance(0.002)
        self._press_pos: tuple[int, int] | None = None
        # observers on the style itself: the trackball style grabs focus on press, so the
        # interactor's own release observers would never hear the release
        self._style.AddObserver("LeftButtonPressEvent", self._on_press)
        self._style.AddObserver("LeftButtonReleaseEvent", self._on_release)
        # no VTK key bindings: 'e'/'q' would end the app, 'w'/'s' switch to wireframe
        self._style.AddObserver("CharEvent", lambda *_: None)
        self._jaw_actors: list[vtkActor] = []
        self._ring_actor = vtkActor()
        self._cyl_actor = vtkActor()
        self._ring_mapper = vtkPolyDataMapper()
        self._cyl_mapper = vtkPolyDataMapper()
        self._ring_actor.SetMapper(self._ring_mapper)
        self._cyl_actor.SetMapper(self._cyl_mapper)
        for a in (self._ring_actor, self._cyl_actor):
            a.GetProperty().SetAmbient(0.35)
            a.GetProperty().SetDiffuse(0.7)
            a.GetProperty().SetSpecular(0.1)
        self._selection_actor = vtkActor()
        self._build_overlays()
        self.render_window.SetMultiSamples(0)
        self._camera_preset = "iso"
        JawView.live_views.add(self)

    # construction
    def _build_overlays(self) -> None:
        self._lut_class = vtkLookupTable()
        self._lut_mod = vtkLookupTable()
        self._lut_mod.SetScaleToLog10()
        self._lut_mod.SetRange(*MODULUS_RANGE_KPA)
        tbl = viridis(np.linspace(0, 1, 256))
        self._lut_mod.SetNumberOfTableValues(256)
        for i, (r, g, b) in enumerate(tbl):
            self._lut_mod.SetTableValue(i, r, g, b, 1.0)
        self._lut_mod.Build()
        self.scalar_bar = vtkScalarBarActor()
        self.scalar_bar.SetNumberOfLabels(4)
        self.scalar_bar.SetMaximumWidthInPixels(110)
        self.scalar_bar.UnconstrainedFontSizeOn()
        self.scalar_bar.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        self.scalar_bar.GetPositionCoordinate().SetValue(0.06, 0.36)
        self.scalar_bar.SetWidth(0.6)
        self.scalar_bar.SetHeight(0.55)
        self.scalar_bar.SetBarRatio(0.35)
        for tp in (self.scalar_bar.GetTitleTextProperty(), self.scalar_bar.GetLabelTextProperty(),
                   self.scalar_bar.GetAnnotationTextProperty()):
            tp.SetColor(0.95, 0.95, 0.95)
            tp.SetFontSize(12)
            tp.ItalicOff()
            tp.ShadowOff()
        self.legend_renderer.AddViewProp(self.scalar_bar)
        self._legend_items: list = []
        self._configure_legend()
        # "no data": a translucent sheet over the whole viewport and a message
        self._no_data_sheet = _viewport_rect(0.0, 0.0, 1.0, 1.0)
        self._no_data_sheet.GetProperty().SetColor(*NO_DATA_RGB)
        self._no_data_sheet.GetProperty().SetOpacity(0.82)
        self._no_data_text = vtkTextActor()
        tp = self._no_data_text.GetTextProperty()
        tp.SetFontSize(30)
        tp.BoldOn()
        tp.SetColor(1.0, 0.85, 0.3)
        tp.SetJustificationToCentered()
        tp.SetVerticalJustificationToCentered()
        self._no_data_text.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        self._no_data_text.GetPositionCoordinate().SetValue(0.5, 0.5)
        self.overlay.AddViewProp(self._no_data_sheet)
        self.overlay.AddViewProp(self._no_data_text)
        self._title = vtkTextActor()
        self._title.GetTextProperty().SetFontSize(14)
        self._title.GetTextProperty().SetColor(0.9, 0.9, 0.9)
        self._title.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        self._title.GetPositionCoordinate().SetValue(0.01, 0.95)
        self.renderer.AddViewProp(self._title)

    def _configure_legend(self) -> None:
        """Class mode: a swatch and a label per class and flag. Modulus mode: a log scalar bar
        (kPa) above the three flag swatches. Both always name their units."""
        for a in self._legend_items:
            self.legend_renderer.RemoveViewProp(a)
        self._legend_items = []
        n = len(self.class_names)
        table = taxel_table(n)
        flags = [(table[n + k], f.text.replace(" than ", " than\n")) for k, f in enumerate(
            (Flag.NO_READING, Flag.SOFTER_THAN_MEASURABLE, Flag.STIFFER_THAN_MEASURABLE))]
        if self.colour_mode == "class":
            self.scalar_bar.SetVisibility(False)
            rows = [(table[i], f"{name}\n{rng}" if rng else name)
                    for i, (name, rng) in enumerate(zip(self.class_names, self.class_ranges, strict=True))]
            self._legend_title("softness class", 0.95)
            self._legend_rows(rows + flags, top=0.88, bottom=0.04)
        else:
            self.scalar_bar.SetVisibility(True)
            self.scalar_bar.SetLookupTable(self._lut_mod)
            self.scalar_bar.SetTitle("")
            self.scalar_bar.SetLabelFormat("%.0f")
            self.scalar_bar.DrawAnnotationsOff()
            self.scalar_bar.SetMaximumNumberOfColors(256)
            self._legend_title("modulus (kPa)", 0.95)
            self._legend_rows(flags, top=0.30, bottom=0.04)
        self._dirty = True

    def _legend_title(self, text: str, y: float) -> None:
        t = vtkTextActor()
        t.SetInput(text)
        tp = t.GetTextProperty()
        tp.SetFontSize(15)
        tp.BoldOn()
        tp.SetColor(0.95, 0.95, 0.95)
        t.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        t.GetPositionCoordinate().SetValue(0.06, y)
        self.legend_renderer.AddViewProp(t)
        self._legend_items.append(t)

    def _legend_rows(self, rows, top: float, bottom: float) -> None:
        step = (top - bottom) / max(len(rows), 1)
        h = min(step * 0.75, 0.09)
        for i, (rgb, label) in enumerate(rows):
            y1 = top - i * step
            y0 = y1 - h
            sw = _viewport_rect(0.06, y0, 0.26, y1)
            sw.GetProperty().SetColor(*(np.asarray(rgb) / 255.0))
            t = vtkTextActor()
            t.SetInput(label)
            tp = t.GetTextProperty()
            tp.SetFontSize(13)
            tp.SetColor(0.95, 0.95, 0.95)
            tp.SetVerticalJustificationToCentered()
            t.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
            t.GetPositionCoordinate().SetValue(0.31, (y0 + y1) / 2)
            for a in (sw, t):
                self.legend_renderer.AddViewProp(a)
                self._legend_items.append(a)

    def _build_geometry(self, rows: int, cols: int, pitch_mm: float) -> None:
        for a in self._jaw_actors:
            self.renderer.RemoveActor(a)
        self._jaw_actors.clear()
        g = TaxelGeometry(rows, cols, pitch_mm)
        self._geometry = g
        self._ring_mapper.SetInputData(g.ring)
        self._cyl_mapper.SetInputData(g.cylinder)
        for m in (self._ring_mapper, self._cyl_mapper):
            m.SetScalarModeToUseCellData()
            m.SetColorModeToDirectScalars()
        self.renderer.AddActor(self._ring_actor)
        self.renderer.AddActor(self._cyl_actor)
        p = pitch_mm
        length = rows * p + 2.5 * p
        width = cols * p + 1.0 * p
        thick = 2.0 * p
        metal = (0.40, 0.42, 0.47)  # darker than every flag colour, so white and grey taxels stand out
        # lower jaw body under the sensor face (top face at z = 0)
        lower = self._box(length, width, thick, (0.4 * p, 0, -thick / 2), metal)
        # distal tip: a rounded nose
        nose = vtkCylinderSource()
        nose.SetRadius(width / 2)
        nose.SetHeight(thick)
        nose.SetResolution(40)
        nose_actor = self._actor(nose, metal)
        nose_actor.RotateX(90)
        nose_actor.SetPosition(-length / 2 + 0.4 * p, 0, -thick / 2)
        nose_actor.SetScale(0.35, 1, 1)
        # hinge at the proximal end
        hinge = vtkCylinderSource()
        hinge.SetRadius(thick * 0.8)
        hinge.SetHeight(width * 1.05)
        hinge.SetResolution(40)
        hinge_actor = self._actor(hinge, (0.55, 0.57, 0.6))
        hx = length / 2 + 0.4 * p
        hinge_actor.SetPosition(hx, 0, 0.2 * thick)
        # upper jaw, opened about the hinge
        upper = self._box(length, width, thick, (0, 0, 0), metal)
        upper.SetOrigin(length / 2, 0, -thick / 2)
        upper.SetPosition(hx - length / 2, 0, 0.2 * thick + thick / 2 + 0.6 * p)
        upper.RotateY(62)  # opened wide and opaque: translucency costs an extra pass per frame
        self._upper_actor = upper
        # shaft
        shaft = vtkCylinderSource()
        shaft.SetRadius(width * 0.42)
        shaft.SetHeight(length * 0.45)
        shaft.SetResolution(40)
        shaft_actor = self._actor(shaft, (0.35, 0.37, 0.42))
        shaft_actor.RotateZ(90)
        shaft_actor.SetPosition(hx + length * 0.225 + thick * 0.6, 0, 0.1 * thick)
        for a in (lower, nose_actor, hinge_actor, upper, shaft_actor):
            a.PickableOff()
            self.renderer.AddActor(a)
            self._jaw_actors.append(a)
        self.set_camera(self._camera_preset)

    def _box(self, lx, ly, lz, centre, rgb) -> vtkActor:
        src = vtkCubeSource()
        src.SetXLength(lx)
        src.SetYLength(ly)
        src.SetZLength(lz)
        src.SetCenter(*centre)
        return self._actor(src, rgb)

    @staticmethod
    def _actor(src, rgb) -> vtkActor:
        m = vtkPolyDataMapper()
        m.SetInputConnection(src.GetOutputPort())
        a = vtkActor()
        a.SetMapper(m)
        a.GetProperty().SetColor(*rgb)
        a.GetProperty().SetSpecular(0.3)
        a.GetProperty().SetSpecularPower(20)
        return a

    # camera
    def set_camera(self, preset: str) -> None:
        """Camera presets: top (looking at the sensor face), side, iso."""
        if preset not in ("top", "side", "iso"):
            raise ValueError(f"camera preset must be top, side or iso, got {preset!r}")
        self._camera_preset = preset
        g = self._geometry
        extent = (g.rows * g.pitch if g else 40.0)
        cam = self.renderer.GetActiveCamera()
        cam.SetFocalPoint(0, 0, 0)
        d = 2.4 * extent
        upper = getattr(self, "_upper_actor", None)
        if upper is not None:
            upper.SetVisibility(preset != "top")  # it would hide the face from above
        if preset == "top":
            cam.SetPosition(0, 0, d)
            cam.SetViewUp(0, 1, 0)
        elif preset == "side":
            cam.SetPosition(0, -d, 0.15 * d)
            cam.SetViewUp(0, 0, 1)
        else:
            cam.SetPosition(-0.2 * d, -0.75 * d, 0.95 * d)
            cam.SetViewUp(0, 0, 1)
        if preset == "top" and g is not None:
            # fit the sensor face, not the whole instrument
            x0, x1, y0, y1, z0, z1 = self._ring_actor.GetBounds()
            m = 0.8 * g.pitch
            self.renderer.ResetCamera(x0 - m, x1 + m, y0 - m, y1 + m, z0, z1)
            cam.Zoom(1.1)
        else:
            # frame everything, then centre on the sensor face and come closer
            self.renderer.ResetCamera()
            fp = np.array(cam.GetFocalPoint())
            pos = np.array(cam.GetPosition())
            cam.SetFocalPoint(0.0, 0.0, 0.0)
            cam.SetPosition(*(pos - fp))
            self.renderer.ResetCameraClippingRange()
            cam.Zoom(1.4)
        self._dirty = True

    # data
    def set_colour_mode(self, mode: str) -> None:
        if mode not in COLOUR_MODES:
            raise ValueError(f"colour mode must be one of {', '.join(COLOUR_MODES)}, got {mode!r}")
        self.colour_mode = mode
        self._configure_legend()
        if self._map is not None:
            self._apply(self._map)

    def set_classes(self, names: list[str], ranges: list[str]) -> None:
        self.class_names, self.class_ranges = list(names), list(ranges)
        self._configure_legend()

    def show_map(self, tmap: TactileMap | None, no_data_reason: str = "") -> None:
        """Stage a map (or "no data" when it is None or not live) for the next render."""
        self._map = tmap
        self._no_data_reason = no_data_reason or "no data: waiting for the sensor"
        if tmap is not None:
            info = tmap.info
            g = self._geometry
            if g is None or (g.rows, g.cols, g.pitch) != (info.rows, info.cols, float(info.pitch_mm)):
                self._build_geometry(info.rows, info.cols, info.pitch_mm)
            self._apply(tmap)
        else:
            self._grey_out()
        self._dirty = True

    def _taxel_rgb(self, tmap: TactileMap) -> np.ndarray:
        n = len(self.class_names)
        if self.colour_mode == "class":
            idx = colour_index(tmap.class_index, tmap.flag, n).ravel()
            return taxel_table(n)[idx]
        flag = np.asarray(tmap.flag).ravel()
        mod = np.asarray(tmap.modulus_kpa, float).ravel()
        rgb = np.zeros((mod.size, 3), np.uint8)
        ok = (flag == Flag.OK) & np.isfinite(mod) & (mod > 0)
        if ok.any():
            lo, hi = np.log10(MODULUS_RANGE_KPA)
            t = np.clip((np.log10(mod[ok]) - lo) / (hi - lo), 0, 1)
            rgb[ok] = np.round(viridis(t) * 255).astype(np.uint8)
        for f, colour in FLAG_RGB.items():
            rgb[flag == f] = np.round(np.array(colour) * 255).astype(np.uint8)
        rgb[(flag == Flag.OK) & ~ok] = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        return rgb

    def _apply(self, tmap: TactileMap) -> None:
        g = self._geometry
        if g is None:
            return
        if not tmap.live:
            self._grey_out()
            return
        g.set_colours(self._taxel_rgb(tmap))
        g.set_protrusion(tmap.tooth_protrusion)
        self._set_no_data(False)

    def _grey_out(self) -> None:
        """No data: every taxel the no-data grey, no protrusion, the sheet over the whole view."""
        g = self._geometry
        if g is not None:
            n = len(self.class_names)
            rgb = np.broadcast_to(taxel_table(n)[no_data_index(n)], (g.rows * g.cols, 3))
            g.set_colours(np.ascontiguousarray(rgb))
            g.set_protrusion(np.zeros(g.rows * g.cols))
        self._set_no_data(True)

    def _set_no_data(self, on: bool) -> None:
        self._no_data_sheet.SetVisibility(on)
        self._no_data_text.SetVisibility(on)
        if on:
            reason = self._no_data_reason
            if reason.startswith("no data"):
                reason = "NO DATA\n" + reason[len("no data"):].lstrip(": ")
            self._no_data_text.SetInput(reason)

    @property
    def no_data_shown(self) -> bool:
        return bool(self._no_data_sheet.GetVisibility())

    def set_title(self, text: str) -> None:
        self._title.SetInput(text)
        self._dirty = True

    # selection
    def highlight(self, taxel: tuple[int, int] | None) -> None:
        g = self._geometry
        self.renderer.RemoveActor(self._selection_actor)
        if g is None or taxel is None:
            self._dirty = True
            return
        src = vtkCylinderSource()
        src.SetRadius(RING_OUTER * g.pitch * 1.08)
        src.SetHeight(0.05 * g.pitch)
        src.SetResolution(SEGMENTS * 2)
        src.CappingOff()
        x, y = g.centres[taxel[0] * g.cols + taxel[1]]
        a = self._actor(src, (1.0, 0.25, 0.1))
        a.RotateX(90)
        a.SetPosition(x, y, RING_HEIGHT * g.pitch + 0.03 * g.pitch)
        a.GetProperty().SetRepresentationToWireframe()
        a.GetProperty().SetLineWidth(3)
        a.PickableOff()
        self._selection_actor = a
        self.renderer.AddActor(a)
        self._dirty = True

    def taxel_display_position(self, row: int, col: int) -> QtCore.QPoint:
        """Widget pixel of a taxel's centre (for tests and keyboard selection)."""
        g = self._geometry
        if g is None:
            raise ValueError("no array shown yet")
        x, y = g.centres[row * g.cols + col]
        self.renderer.SetWorldPoint(x, y, RING_HEIGHT * g.pitch, 1.0)
        self.renderer.WorldToDisplay()
        dx, dy, _ = self.renderer.GetDisplayPoint()
        h = self.render_window.GetSize()[1]
        ratio = self.vtk_widget.devicePixelRatioF() or 1.0
        return QtCore.QPoint(int(round(dx / ratio)), int(round((h - dy) / ratio)))

    def pick(self, x_px: int, y_px: int) -> tuple[int, int] | None:
        """Taxel under display pixel (VTK coordinates, origin bottom-left), or None."""
        g = self._geometry
        if g is None:
            return None
        if not self._picker.Pick(x_px, y_px, 0, self.renderer):
            return None
        actor = self._picker.GetActor()
        cell = self._picker.GetCellId()
        if cell < 0 or actor not in (self._ring_actor, self._cyl_actor):
            return None
        return g.taxel_of_cell("ring" if actor is self._ring_actor else "cyl", cell)

    def _on_press(self, _obj, _event) -> None:
        self._press_pos = self.interactor.GetEventPosition()
        self._style.OnLeftButtonDown()

    def _on_release(self, _obj, _event) -> None:
        self._style.OnLeftButtonUp()
        pos = self.interactor.GetEventPosition()
        start, self._press_pos = self._press_pos, None
        if start is None or math.dist(start, pos) > 4:
            return
        hit = self.pick(*pos)
        if hit is not None:
            self.taxelPicked.emit(*hit)

    # drawing
    def render(self) -> bool:
        """Draw once if something changed; never after close or while hidden."""
        if self._closed or not shiboken6.isValid(self) or not self.isVisible():
            return False
        if not self._dirty:
            return False
        self._dirty = False
        self.render_window.Render()
        JawView.renders += 1
        return True

    def mark_dirty(self) -> None:
        self._dirty = True

    def grab_image(self):
        """The rendered picture as a QImage (VTK's own pixels: QWidget.grab() never has them)."""
        from PySide6 import QtGui
        if self._closed:
            raise RuntimeError("the jaw view is closed")
        self._dirty = True
        self.render()
        w2i = vtkWindowToImageFilter()
        w2i.SetInput(self.render_window)
        w2i.SetInputBufferTypeToRGB()
        w2i.ReadFrontBufferOff()
        w2i.Update()
        img = w2i.GetOutput()
        w, h, _ = img.GetDimensions()
        arr = numpy_support.vtk_to_numpy(img.GetPointData().GetScalars()).reshape(h, w, 3)
        arr = np.ascontiguousarray(arr[::-1])
        qimg = QtGui.QImage(arr.data, w, h, 3 * w, QtGui.QImage.Format.Format_RGB888)
        return qimg.copy()

    def close_view(self) -> None:
        """Release the render window; after this nothing renders."""
        if self._closed:
            return
        self._closed = True
        self.render_window.Finalize()
        self.vtk_widget.close()
        JawView.live_views.discard(self)

    def closeEvent(self, event) -> None:
        self.close_view()
        super().closeEvent(event)
