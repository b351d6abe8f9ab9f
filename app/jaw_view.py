"""The 3D grasper jaw: upper and lower jaw, the taxel array on the lower jaw's face.

Each taxel is its rigid cylinder inside a compliant ring, coloured by softness
class or by modulus (log scale); the array's drawing (``app.jaw_taxels``) is
built once per array shape, and a new map only rewrites one colour and one
height per taxel; an alert's taxels are outlined in its kind's colour
(``app.jaw_alerts``). The window renders once per new map; the legend and the
"no data" layer are drawn only while they show something. Nothing here runs off
the GUI thread, and nothing renders after ``close()``.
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
from PySide6 import QtCore, QtGui, QtWidgets
from vtkmodules.util import numpy_support
from vtkmodules.vtkFiltersSources import vtkCylinderSource
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkRenderer,
    vtkRenderWindow,
    vtkTextActor,
    vtkWindowToImageFilter,
)

from app.choices import CAMERAS
from app.colour_modes import colour_mode, colours_for
from app.jaw_alerts import AlertOutlines
from app.jaw_geometry import (
    OPEN_ANGLE_DEG,
    RING_HEIGHT,
    RING_OUTER,
    SEGMENTS,
    instrument_actors,
    solid_actor,
    upper_jaw_lift_mm,
    viewport_rect,
)
from app.jaw_legend import JawLegend
from app.jaw_taxels import TaxelArray, taxel_array
from app.palette import NO_DATA_RGB, no_data_index, taxel_table
from feedback.types import TactileMap

vtkmodules.qt.PyQtImpl = "PySide6"
from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor  # noqa: E402

LEGEND_X = 0.74  # the legend's renderer takes the right of the view from here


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
        self._colours = colour_mode(self.colour_mode)
        self._legend_colours = self._colours  # what the legend shows (a force-only map's own)
        self._upper_actor: vtkActor | None = None
        self.upper_jaw_lift_mm: float | None = None  # None: open; else closed at the measured jaw gap
        self._upper_open_position = (0.0, 0.0, 0.0)
        self._closed = False
        self._geometry: TaxelArray | None = None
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
        self._press_pos: tuple[int, int] | None = None
        # observers on the style itself: the trackball style grabs focus on press, so the
        # interactor's own release observers would never hear the release
        self._style.AddObserver("LeftButtonPressEvent", self._on_press)
        self._style.AddObserver("LeftButtonReleaseEvent", self._on_release)
        # no VTK key bindings: 'e'/'q' would end the app, 'w'/'s' switch to wireframe
        self._style.AddObserver("CharEvent", lambda *_: None)
        self._jaw_actors: list[vtkActor] = []
        self._selection_actor = vtkActor()
        self._build_overlays()
        self.alert_outlines = AlertOutlines(self.renderer)
        self.render_window.SetMultiSamples(0)
        # VTK draws into its own framebuffer and copies it to the window's; "to hardware" also
        # copies the depth buffer through a shader over the whole window (a fifth of a frame on
        # llvmpipe) that nothing here reads: copy the colour only, the same pixels
        self.render_window.SetFrameBlitModeToBlitToCurrent()
        # the legend's pixels stay in VTK's framebuffer from one frame to the next: it is drawn
        # only when it could have changed (see _before_render)
        self._legend_drawn: tuple | None = None
        self.render_window.AddObserver("StartEvent", self._before_render)
        self._camera_preset = "iso"
        JawView.live_views.add(self)

    # construction
    def _build_overlays(self) -> None:
        self._legend = JawLegend(self.legend_renderer)
        self._configure_legend()
        # "no data": a translucent sheet over the whole viewport and a message
        self._no_data_sheet = viewport_rect(0.0, 0.0, 1.0, 1.0)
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
        self._legend_colours = colours_for(self._map, self._colours)
        self._legend.configure(self._legend_colours.legend(self.class_names, self.class_ranges))
        self._legend_drawn = None
        self._dirty = True

    def _before_render(self, *_) -> None:
        """Draw the legend's renderer only if its pixels may have changed since it last drew.

        Every render of the window (ours, Qt's paint, the mouse) passes here. The legend
        redraws on a new legend, a new window size (a new framebuffer), and while the "no
        data" layer blends over it (and once after, to take the sheet off).
        """
        key = (tuple(self.render_window.GetSize()), bool(self.overlay.GetDraw()))
        draw = key[1] or key != self._legend_drawn
        self.legend_renderer.SetDraw(draw)
        self._legend_drawn = key

    def _build_geometry(self, rows: int, cols: int, pitch_mm: float) -> None:
        for a in self._jaw_actors:
            self.renderer.RemoveActor(a)
        self._jaw_actors.clear()
        g = taxel_array(rows, cols, pitch_mm)
        self._geometry = g
        for a in g.actors:
            a.GetProperty().SetAmbient(0.35)
            a.GetProperty().SetDiffuse(0.7)
            a.GetProperty().SetSpecular(0.1)
        actors, self._upper_actor = instrument_actors(rows, cols, pitch_mm)
        self.upper_jaw_lift_mm = None
        self._upper_open_position = tuple(self._upper_actor.GetPosition())
        for a in (*g.actors, *actors):
            # every part is closed or seen from one side only: culling the faces turned away
            # halves what a software renderer shades, and changes no pixel
            a.GetProperty().BackfaceCullingOn()
            self.renderer.AddActor(a)
            self._jaw_actors.append(a)
        self.set_camera(self._camera_preset)

    # camera
    def set_camera(self, preset: str) -> None:
        """Camera presets: top (looking at the sensor face), side, iso."""
        if preset not in CAMERAS:
            raise ValueError(f"camera preset must be one of {', '.join(CAMERAS)}, got {preset!r}")
        self._camera_preset = preset
        g = self._geometry
        extent = (g.rows * g.pitch if g else 40.0)
        cam = self.renderer.GetActiveCamera()
        cam.SetFocalPoint(0, 0, 0)
        d = 2.4 * extent
        if self._upper_actor is not None:
            self._upper_actor.SetVisibility(preset != "top")  # it would hide the face from above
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
            x0, x1, y0, y1, z0, z1 = g.face_bounds
            m = 0.8 * g.pitch
            self.renderer.ResetCamera(x0 - m, x1 + m, y0 - m, y1 + m, z0, z1)
            cam.Zoom(1.1)
            self._fit_in_view([(x, y, z1) for x in (x0 - m, x1 + m) for y in (y0 - m, y1 + m)])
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

    def _fit_in_view(self, points: list[tuple[float, float, float]]) -> None:
        """Zoom out until every point is in the viewport (a long array's ends, 64 x 9); else leave it."""
        for _ in range(3):
            view = []
            for p in points:
                self.renderer.SetWorldPoint(*p, 1.0)
                self.renderer.WorldToView()
                view.extend(self.renderer.GetViewPoint()[:2])
            reach = max(abs(v) for v in view)
            if reach <= 1.0:
                return
            self.renderer.GetActiveCamera().Zoom(0.99 / reach)

    # data
    def set_colour_mode(self, mode: str) -> None:
        """Colour by a registered colour mode (``app.colour_modes``); an unknown name is an error."""
        self._colours = colour_mode(mode)
        self.colour_mode = mode
        self._configure_legend()
        if self._map is not None:
            self._apply(self._map)

    def show_map(self, tmap: TactileMap | None, no_data_reason: str = "") -> None:
        """Stage a map (or "no data" when it is None or not live) for the next render.

        Only a map that changes the picture (a colour, a cylinder's height, an alert's
        outline, the "no data" sheet or its text) needs a render: one that colours and
        lifts every taxel as the one on screen does is already on screen
        (``up_to_date``). At 64x64 about half the maps of a held grasp are such.
        """
        self._map = tmap
        self._no_data_reason = no_data_reason or "no data: waiting for the sensor"
        if tmap is not None:
            info = tmap.info
            g = self._geometry
            if g is None or (g.rows, g.cols, g.pitch) != (info.rows, info.cols, float(info.pitch_mm)):
                self._build_geometry(info.rows, info.cols, info.pitch_mm)
            changed = self._apply(tmap)
        else:
            changed = self._grey_out()
        self._dirty = self._dirty or changed

    def _set_jaw_gap(self, tmap: TactileMap | None) -> bool:
        """Draw the upper jaw closed at the jaw gap the map measured (the thickness it read with, if no encoder
        reports one) while the jaw holds tissue, parallel to the face, by its edges only (it would hide the
        face from the side); open wide when nothing is grasped. True if it moved."""
        gap = math.nan
        t = None if tmap is None or not tmap.live else tmap.thickness
        if t is not None and np.asarray(tmap.contact).any():
            gap = t.gap_mm if math.isfinite(t.gap_mm) else t.mm
        g = self._geometry
        lift = upper_jaw_lift_mm(gap, g.pitch) if g is not None else None
        if self._upper_actor is None or (lift is None and self.upper_jaw_lift_mm is None) or (
                lift is not None and self.upper_jaw_lift_mm is not None and abs(lift - self.upper_jaw_lift_mm) < 0.05):
            return False
        self.upper_jaw_lift_mm = lift
        a = self._upper_actor
        x, y, z = self._upper_open_position
        prop = a.GetProperty()
        if lift is None:
            a.SetOrientation(0.0, OPEN_ANGLE_DEG, 0.0)
            a.SetPosition(x, y, z)
            prop.SetRepresentationToSurface()
        else:
            a.SetOrientation(0.0, 0.0, 0.0)
            a.SetPosition(x, y, z + lift)
            prop.SetRepresentationToWireframe()
            prop.SetLineWidth(2.0)
        return True

    def _apply(self, tmap: TactileMap) -> bool:
        """Stage ``tmap``'s picture; True if it differs from the one staged before."""
        g = self._geometry
        if g is None:
            return True
        if not tmap.live:
            return self._grey_out()
        colours = colours_for(tmap, self._colours)
        if colours is not self._legend_colours:  # a force-only sensor's map: its own legend
            self._configure_legend()
        changed = g.set_colours(colours.shown_rgb(tmap, len(self.class_names)))
        changed = g.set_protrusion(tmap.tooth_protrusion) or changed
        changed = self.alert_outlines.show(tmap, g) or changed
        changed = self._set_jaw_gap(tmap) or changed
        return self._set_no_data(False) or changed

    def _grey_out(self) -> bool:
        """No data: every taxel the no-data grey, no protrusion, the sheet over the whole view."""
        g = self._geometry
        changed = False
        if g is not None:
            n = len(self.class_names)
            rgb = np.broadcast_to(taxel_table(n)[no_data_index(n)], (g.rows * g.cols, 3))
            changed = g.set_colours(np.ascontiguousarray(rgb))
            changed = g.set_protrusion(np.zeros(g.rows * g.cols)) or changed
        changed = self.alert_outlines.show(None, g) or changed
        return self._set_no_data(True) or changed

    def _set_no_data(self, on: bool) -> bool:
        """Show or hide the "no data" sheet and its text; True if the picture changes."""
        reason = self._no_data_reason
        if reason.startswith("no data"):
            reason = "NO DATA\n" + reason[len("no data"):].lstrip(": ")
        if on == bool(self._no_data_sheet.GetVisibility()) and (not on or reason == self._no_data_text.GetInput()):
            return False
        self._no_data_sheet.SetVisibility(on)
        self._no_data_text.SetVisibility(on)
        self.overlay.SetDraw(on)  # an empty layer still costs a pass on a software renderer
        if on:
            self._no_data_text.SetInput(reason)
        return True

    @property
    def no_data_shown(self) -> bool:
        return bool(self._no_data_sheet.GetVisibility())

    @property
    def up_to_date(self) -> bool:
        """The window shows what was staged (nothing waits for a render), and is open and visible."""
        return (not self._dirty and not self._closed and shiboken6.isValid(self) and self.isVisible())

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
        a = solid_actor(src, (1.0, 0.25, 0.1))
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
        ends = []
        for depth in (0.0, 1.0):  # the ray through the pixel, from the near to the far plane
            self.renderer.SetDisplayPoint(x_px, y_px, depth)
            self.renderer.DisplayToWorld()
            x, y, z, w = self.renderer.GetWorldPoint()
            ends.append(np.array([x, y, z]) / w)
        return g.taxel_on_ray(*ends)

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
