"""Where an alert is on the jaw: the outline of its taxels on the sensor face, one colour per kind.

A pulsing vessel is outlined in magenta, a stiff spot in white and a buried lump
(raised pressure over an ordinary surface) in orange, drawn over
the taxels' class colours (which keep saying how soft each taxel is); the
outline follows the alert's taxels map by map and goes when the alert clears.
The outline of a set of taxels is the edges of their pitch squares that no
other taxel of the set shares, lifted just above the rings. A taxel the health
checks masked (``TactileMap.sensor_fault``) is hatched in red over the
no-data grey: it reads nothing, so nothing under it can be seen.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkRenderer, vtkTextActor

from app.jaw_geometry import RING_HEIGHT

OUTLINED_KINDS = {  # kind: (RGB, line width px, what the caption calls it)
    "vessel": ((1.0, 0.2, 0.85), 6.0, "pulsing vessel"),
    "stiff_spot": ((1.0, 1.0, 1.0), 3.0, "stiff spot"),
    "buried_lump": ((1.0, 0.6, 0.1), 4.0, "buried lump"),
}
COLOUR_NAMES = {"vessel": "magenta", "stiff_spot": "white", "buried_lump": "orange"}
HATCH_RGB, HATCH_WIDTH = (1.0, 0.1, 0.1), 3.0  # red: orange outlines a buried lump
# a masked taxel's hatching, in taxel units about its centre: three diagonals and its square
_HATCH = np.array([((-0.5, -0.5), (0.5, 0.5)), ((0.0, -0.5), (0.5, 0.0)), ((-0.5, 0.0), (0.0, 0.5)),
                   ((-0.5, -0.5), (-0.5, 0.5)), ((0.5, -0.5), (0.5, 0.5)), ((-0.5, -0.5), (0.5, -0.5)),
                   ((-0.5, 0.5), (0.5, 0.5))])


def hatch_segments(taxels) -> np.ndarray:
    """``(n, 2, 2)`` (row, col) segments hatching each of ``taxels``."""
    centres = np.asarray(list(taxels), dtype=float).reshape(-1, 1, 1, 2)
    return (centres + _HATCH[None]).reshape(-1, 2, 2)


def outline_segments(taxels, rows: int, cols: int) -> np.ndarray:
    """``(n, 2, 2)`` (row, col) corner pairs of the set's boundary, in taxel units (corners at +-0.5)."""
    inside = np.zeros((rows + 2, cols + 2), dtype=bool)
    for r, c in taxels:
        if 0 <= r < rows and 0 <= c < cols:
            inside[r + 1, c + 1] = True
    segments = []
    for r, c in zip(*np.nonzero(inside[1:-1, 1:-1]), strict=True):
        for dr, dc, a, b in ((-1, 0, (-0.5, -0.5), (-0.5, 0.5)), (1, 0, (0.5, -0.5), (0.5, 0.5)),
                             (0, -1, (-0.5, -0.5), (0.5, -0.5)), (0, 1, (-0.5, 0.5), (0.5, 0.5))):
            if not inside[r + 1 + dr, c + 1 + dc]:
                segments.append(((r + a[0], c + a[1]), (r + b[0], c + b[1])))
    return np.asarray(segments, dtype=float).reshape(-1, 2, 2)


class AlertOutlines:
    """One line actor per outlined kind in ``renderer``; ``show(tmap, geometry)`` updates them."""

    def __init__(self, renderer: vtkRenderer) -> None:
        self._actors: dict[str, vtkActor] = {}
        self._shown: dict[str, tuple] = {}
        for kind, (rgb, width, _) in OUTLINED_KINDS.items():
            a = vtkActor()
            a.SetMapper(vtkPolyDataMapper())
            a.GetProperty().SetColor(*rgb)
            a.GetProperty().SetLineWidth(width)
            a.GetProperty().LightingOff()
            a.PickableOff()
            a.SetVisibility(False)
            renderer.AddActor(a)
            self._actors[kind] = a
            self._shown[kind] = ()
        self.hatch = vtkActor()  # the taxels the health checks masked
        self.hatch.SetMapper(vtkPolyDataMapper())
        self.hatch.GetProperty().SetColor(*HATCH_RGB)
        self.hatch.GetProperty().SetLineWidth(HATCH_WIDTH)
        self.hatch.GetProperty().LightingOff()
        self.hatch.PickableOff()
        self.hatch.SetVisibility(False)
        renderer.AddActor(self.hatch)
        self._hatched: tuple = ()
        self.caption = vtkTextActor()  # says what an outline means while one shows
        self.caption.GetTextProperty().SetFontSize(14)
        self.caption.GetTextProperty().SetColor(0.95, 0.95, 0.95)
        self.caption.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        self.caption.GetPositionCoordinate().SetValue(0.01, 0.02)
        self.caption.SetVisibility(False)
        renderer.AddViewProp(self.caption)

    def shown(self, kind: str) -> tuple:
        """The taxels outlined for ``kind`` now (empty: none)."""
        return self._shown[kind]

    @property
    def hatched(self) -> tuple:
        """The masked taxels hatched now (empty: none)."""
        return self._hatched

    def show(self, tmap, geometry) -> bool:
        """Outline the active alerts of ``tmap`` (None or not live: none); True if anything changed."""
        active = {} if tmap is None or not tmap.live else {a.kind: tuple(a.taxels) for a in tmap.alerts}
        changed = False
        for kind, actor in self._actors.items():
            taxels = active.get(kind, ()) if geometry is not None else ()
            if taxels == self._shown[kind]:
                continue
            changed = True
            self._shown[kind] = taxels
            actor.SetVisibility(bool(taxels))
            if taxels:
                actor.GetMapper().SetInputData(_lines(outline_segments(taxels, geometry.rows, geometry.cols),
                                                      geometry))
        fault = None if tmap is None or not tmap.live or geometry is None else tmap.sensor_fault
        hatched = () if fault is None else tuple(map(tuple, np.argwhere(np.asarray(fault) != 0).tolist()))
        if hatched != self._hatched:
            changed = True
            self._hatched = hatched
            self.hatch.SetVisibility(bool(hatched))
            if hatched:
                self.hatch.GetMapper().SetInputData(_lines(hatch_segments(hatched), geometry))
        if changed:
            named = [f"{OUTLINED_KINDS[k][2]} ({COLOUR_NAMES[k]} outline)" for k in OUTLINED_KINDS if self._shown[k]]
            if self._hatched:
                named.append(f"sensor fault: {len(self._hatched)} masked (red hatching)")
            self.caption.SetInput("  |  ".join(named))
            self.caption.SetVisibility(bool(named))
        return changed


def _lines(segments: np.ndarray, geometry) -> vtkPolyData:
    """The segments (taxel units) as VTK lines on the face, through the taxel centres' frame."""
    centres = np.asarray(geometry.centres, dtype=float).reshape(geometry.rows, geometry.cols, 2)
    origin = centres[0, 0]
    along_row = (centres[1, 0] - origin) if geometry.rows > 1 else np.array([geometry.pitch, 0.0])
    along_col = (centres[0, 1] - origin) if geometry.cols > 1 else np.array([0.0, geometry.pitch])
    rc = segments.reshape(-1, 2)
    xy = origin + rc[:, :1] * along_row + rc[:, 1:] * along_col
    z = np.full((len(xy), 1), RING_HEIGHT * geometry.pitch + 0.08 * geometry.pitch)
    points = vtkPoints()
    points.SetData(numpy_support.numpy_to_vtk(np.ascontiguousarray(np.hstack([xy, z])), deep=True))
    n = len(segments)
    lines = vtkCellArray()  # segment i joins points 2i and 2i+1
    lines.SetData(numpy_support.numpy_to_vtkIdTypeArray(np.arange(0, 2 * n + 1, 2, dtype=np.int64), deep=True),
                  numpy_support.numpy_to_vtkIdTypeArray(np.arange(2 * n, dtype=np.int64), deep=True))
    poly = vtkPolyData()
    poly.SetPoints(points)
    poly.SetLines(lines)
    return poly
