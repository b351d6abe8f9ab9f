"""The taxel array as the jaw view draws it, built once per array shape.

Up to ``MAX_3D_TAXELS`` taxels, each is a compliant ring and a rigid cylinder
that rises with the tooth protrusion: one glyph-instanced mapper for the rings
and one for the cylinders, so a new map rewrites one colour (and one height)
per taxel and the GPU, or llvmpipe, draws one small mesh many times. Beyond
that a taxel is a few pixels wide and tens of thousands of facets would cost
more than the picture shows: the face is one quad textured with a disc and a
ring per taxel (the protrusion is not drawn). Picking is geometry, not a VTK
picker: the ray from the camera meets the cylinder tops and the face plane.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkImageData, vtkPolyData
from vtkmodules.vtkFiltersSources import vtkPlaneSource
from vtkmodules.vtkRenderingCore import vtkActor, vtkGlyph3DMapper, vtkPolyDataMapper, vtkTexture

from app.jaw_geometry import MAX_PROTRUSION, RIGID_RADIUS, RING_HEIGHT, RING_OUTER, SEGMENTS

# A cylinder's drawn protrusion follows the reading when it moves by more than this (of the
# full protrusion, MAX_PROTRUSION pitches): 0.005 pitch, 0.14 px at the default window's
# ~30 px a pitch, 0.5 px at 100 px. The readings' noise, about 0.001 rms, stays under it.
PROTRUSION_DEADBAND = 0.01

MAX_3D_TAXELS = 512  # above this the face is an image (64x64 in 3D: 170k facets, 70 ms a frame on llvmpipe)
FACE_RGB = (102, 107, 120)  # between taxels in the face image: the jaw's metal as lit from above
_UCHAR = numpy_support.get_vtk_array_type(np.uint8)


def ring_tint(taxel_rgb: np.ndarray) -> np.ndarray:
    """The ring's colour: a lighter tint of the taxel's (uint8 RGB)."""
    return (taxel_rgb.astype(np.uint16) * 3 // 4 + 64).astype(np.uint8)


def _mesh(polygons: list[np.ndarray], normals: list[tuple[float, float, float]]) -> vtkPolyData:
    """Flat-shaded polydata: each polygon its own points, each with its face normal."""
    sizes = np.array([len(p) for p in polygons])
    pd = vtkPolyData()
    vp = vtkPoints()
    vp.SetData(numpy_support.numpy_to_vtk(np.ascontiguousarray(np.concatenate(polygons), float), deep=True))
    pd.SetPoints(vp)
    cells = vtkCellArray()
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    cells.SetData(numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_support.numpy_to_vtkIdTypeArray(np.arange(offsets[-1], dtype=np.int64), deep=True))
    pd.SetPolys(cells)
    nrm = numpy_support.numpy_to_vtk(np.ascontiguousarray(np.repeat(np.asarray(normals, float), sizes, axis=0)),
                                     deep=True)
    nrm.SetName("normals")
    pd.GetPointData().SetNormals(nrm)
    return pd


def _circle(radius: float, s: int, z: float) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, s, endpoint=False)
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(s, z)], axis=1)


def ring_mesh(pitch: float, s: int = SEGMENTS) -> vtkPolyData:
    """One ring at the origin, at ring height: a quad per segment between the rigid and outer radius."""
    inner, outer = _circle(RIGID_RADIUS * pitch, s, RING_HEIGHT * pitch), _circle(RING_OUTER * pitch, s, RING_HEIGHT * pitch)
    k = np.arange(s)
    k1 = (k + 1) % s
    quads = [np.stack([inner[i], outer[i], outer[j], inner[j]]) for i, j in zip(k, k1, strict=True)]  # anticlockwise from above
    return _mesh(quads, [(0.0, 0.0, 1.0)] * s)


def cylinder_mesh(pitch: float, s: int = SEGMENTS) -> vtkPolyData:
    """One rigid cylinder at the origin from z = 0 to z = 1 (scaled per taxel), sides and a top cap."""
    bottom, top = _circle(RIGID_RADIUS * pitch, s, 0.0), _circle(RIGID_RADIUS * pitch, s, 1.0)
    k = np.arange(s)
    k1 = (k + 1) % s
    sides = [np.stack([bottom[i], bottom[j], top[j], top[i]]) for i, j in zip(k, k1, strict=True)]
    mid = 2 * np.pi * (k + 0.5) / s
    normals = [(float(np.cos(m)), float(np.sin(m)), 0.0) for m in mid]
    centre = np.array([[0.0, 0.0, 1.0]])
    fan = [np.concatenate([centre, top[[i, j]]]) for i, j in zip(k, k1, strict=True)]
    return _mesh(sides + fan, normals + [(0.0, 0.0, 1.0)] * s)


class TaxelArray:
    """What every drawing of the array shares: centres, colours in, picking out."""

    def __init__(self, rows: int, cols: int, pitch_mm: float) -> None:
        self.rows, self.cols, self.pitch = rows, cols, float(pitch_mm)
        r_idx, c_idx = np.divmod(np.arange(rows * cols), cols)
        p = self.pitch
        self.centres = np.stack([(r_idx - (rows - 1) / 2) * p, (c_idx - (cols - 1) / 2) * p], axis=1)
        self.actors: list[vtkActor] = []

    @property
    def face_bounds(self) -> tuple[float, float, float, float, float, float]:
        """Bounds of the array's rings (x0, x1, y0, y1, z0, z1), for the top camera."""
        hx = (self.rows - 1) / 2 * self.pitch + RING_OUTER * self.pitch
        hy = (self.cols - 1) / 2 * self.pitch + RING_OUTER * self.pitch
        return (-hx, hx, -hy, hy, 0.0, RING_HEIGHT * self.pitch)

    def top_heights(self) -> np.ndarray:
        """Height of each taxel's top (mm): the ring's, or the raised cylinder's."""
        return np.full(self.rows * self.cols, RING_HEIGHT * self.pitch)

    def taxel_on_ray(self, near: np.ndarray, far: np.ndarray) -> tuple[int, int] | None:
        """The taxel whose top (cylinder or ring) the ray from ``near`` to ``far`` meets first."""
        d = far - near
        if abs(d[2]) < 1e-12:
            return None
        rings = np.full(len(self.centres), RING_HEIGHT * self.pitch)
        best = None
        for heights, radius in ((self.top_heights(), RIGID_RADIUS), (rings, RING_OUTER)):
            t = (heights - near[2]) / d[2]  # along the ray to each taxel's top plane
            xy = near[None, :2] + t[:, None] * d[None, :2]
            dist = np.hypot(*(xy - self.centres).T)
            hit = (dist <= radius * self.pitch) & (t >= 0)
            if hit.any():
                i = int(np.flatnonzero(hit)[np.argmin(t[hit])])
                if best is None or t[i] < best[0]:
                    best = (t[i], i)
        return None if best is None else divmod(best[1], self.cols)


class GlyphTaxels(TaxelArray):
    """Rings and rising cylinders, one glyph-instanced mapper each (arrays up to MAX_3D_TAXELS)."""

    def __init__(self, rows: int, cols: int, pitch_mm: float) -> None:
        super().__init__(rows, cols, pitch_mm)
        n = rows * cols
        pts = vtkPoints()
        pts.SetData(numpy_support.numpy_to_vtk(np.column_stack([self.centres, np.zeros(n)]), deep=True))
        self.ring_rgb = np.zeros((n, 3), np.uint8)
        self.cyl_rgb = np.zeros((n, 3), np.uint8)
        self._scale = np.ones((n, 3))
        self._scale[:, 2] = RING_HEIGHT * self.pitch
        self._lift = np.zeros(n)  # each cylinder's drawn protrusion (0..1)
        self._arrays = []
        for source, rgb, scaled in ((ring_mesh(self.pitch), self.ring_rgb, False),
                                    (cylinder_mesh(self.pitch), self.cyl_rgb, True)):
            inst = vtkPolyData()
            inst.SetPoints(pts)
            colours = numpy_support.numpy_to_vtk(rgb, deep=False, array_type=_UCHAR)
            colours.SetName("colour")
            inst.GetPointData().AddArray(colours)
            m = vtkGlyph3DMapper()
            m.SetInputData(inst)
            m.SetSourceData(source)
            m.OrientOff()
            m.SetScalarModeToUsePointFieldData()
            m.SelectColorArray("colour")
            m.SetColorModeToDirectScalars()
            if scaled:
                scale = numpy_support.numpy_to_vtk(self._scale, deep=False)
                scale.SetName("scale")
                inst.GetPointData().AddArray(scale)
                m.SetScaleArray("scale")
                m.SetScaleModeToScaleByVectorComponents()
                self._scale_vtk = scale
            else:
                m.ScalingOff()
            a = vtkActor()
            a.SetMapper(m)
            self.actors.append(a)
            self._arrays.append((inst, colours))

    def set_colours(self, taxel_rgb: np.ndarray) -> bool:
        """Per-taxel uint8 RGB (n, 3): rigid tops get the colour, rings a lighter tint of it.

        Unchanged colours (most maps: a class holds while the force moves) leave the mappers
        alone: a modified input makes VTK rebuild every instance. True if they changed.
        """
        if np.array_equal(self.cyl_rgb, taxel_rgb):
            return False
        self.cyl_rgb[:] = taxel_rgb
        self.ring_rgb[:] = ring_tint(taxel_rgb)
        for inst, colours in self._arrays:
            colours.Modified()
            inst.Modified()
        return True

    def set_protrusion(self, protrusion: np.ndarray) -> bool:
        """Lift each rigid cylinder's top by its relative protrusion (0..1) times MAX_PROTRUSION pitches.

        A cylinder moves when its protrusion moves by more than PROTRUSION_DEADBAND (or
        drops to none): a reading's noise (about 0.001 rms) would otherwise change every
        map's picture by a hundredth of a pixel and make every map a render. True if a
        height changed.
        """
        lift = np.clip(np.nan_to_num(np.asarray(protrusion, float).ravel(), nan=0.0), 0.0, 1.0)
        move = (np.abs(lift - self._lift) > PROTRUSION_DEADBAND) | ((lift == 0) & (self._lift != 0))
        if not move.any():
            return False
        self._lift[move] = lift[move]
        height = (RING_HEIGHT + MAX_PROTRUSION * self._lift) * self.pitch
        self._scale[:, 2] = height
        self._scale_vtk.Modified()
        self._arrays[1][0].Modified()
        return True

    def top_heights(self) -> np.ndarray:
        return self._scale[:, 2].copy()


class FaceImage(TaxelArray):
    """The face as one textured quad: a disc in the taxel's colour inside a ring in its tint."""

    def __init__(self, rows: int, cols: int, pitch_mm: float) -> None:
        super().__init__(rows, cols, pitch_mm)
        k = int(np.clip(512 // max(rows, cols), 4, 16))  # texels per taxel
        u = (np.arange(k) + 0.5) / k - 0.5  # texel centres in pitches from the taxel's centre
        r = np.hypot(u[:, None], u[None, :])
        cell = np.where(r <= RIGID_RADIUS, 0, np.where(r <= RING_OUTER, 1, 2))  # disc, ring, face
        # texel (i, j) of the image: x along rows (i), y along cols (j)
        taxel = (np.arange(rows)[:, None, None, None] * cols + np.arange(cols)[None, :, None, None])
        taxel = np.broadcast_to(taxel, (rows, cols, k, k))
        part = np.broadcast_to(cell, (rows, cols, k, k))
        n = rows * cols
        # image row = y (cols, texel j), image column = x (rows, texel i)
        index = np.where(part == 2, 2 * n, taxel + n * part).transpose(1, 3, 0, 2).reshape(cols * k, rows * k)
        self._index = np.ascontiguousarray(index)
        self._palette = np.zeros((2 * n + 1, 3), np.uint8)
        self._palette[2 * n] = FACE_RGB
        self._rgb = np.zeros((cols * k, rows * k, 3), np.uint8)
        self._shown = False  # the texture is still all black, not yet the palette's picture
        img = vtkImageData()
        img.SetDimensions(rows * k, cols * k, 1)
        self._texels = numpy_support.numpy_to_vtk(self._rgb.reshape(-1, 3), deep=False, array_type=_UCHAR)
        img.GetPointData().SetScalars(self._texels)
        self._image = img
        tex = vtkTexture()
        tex.SetInputData(img)
        tex.InterpolateOn()
        tex.SetColorModeToDirectScalars()
        plane = vtkPlaneSource()
        x0, x1, y0, y1 = -rows * self.pitch / 2, rows * self.pitch / 2, -cols * self.pitch / 2, cols * self.pitch / 2
        z = RING_HEIGHT * self.pitch
        plane.SetOrigin(x0, y0, z)
        plane.SetPoint1(x1, y0, z)
        plane.SetPoint2(x0, y1, z)
        m = vtkPolyDataMapper()
        m.SetInputConnection(plane.GetOutputPort())
        m.ScalarVisibilityOff()
        a = vtkActor()
        a.SetMapper(m)
        a.SetTexture(tex)
        self.actors.append(a)

    def set_colours(self, taxel_rgb: np.ndarray) -> bool:
        """Unchanged colours leave the texture alone (a new one is rebuilt and sent to the GPU).

        True if they changed.
        """
        n = self.rows * self.cols
        if self._shown and np.array_equal(self._palette[:n], taxel_rgb):
            return False
        self._shown = True
        self._palette[:n] = taxel_rgb
        self._palette[n:2 * n] = ring_tint(taxel_rgb)
        np.take(self._palette, self._index, axis=0, out=self._rgb)
        self._texels.Modified()
        self._image.Modified()
        return True

    def set_protrusion(self, protrusion: np.ndarray) -> bool:
        """Not drawn: at this density a taxel is a few pixels wide (nothing changes)."""
        return False


def taxel_array(rows: int, cols: int, pitch_mm: float) -> GlyphTaxels | FaceImage:
    """The drawing of a rows x cols array: 3D glyphs up to MAX_3D_TAXELS taxels, else the face image."""
    if rows * cols <= MAX_3D_TAXELS:
        return GlyphTaxels(rows, cols, pitch_mm)
    return FaceImage(rows, cols, pitch_mm)
