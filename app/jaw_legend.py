"""The jaw view's legend: what each colour means, in the renderer right of the jaw.

What it shows is the colour mode's ``Legend`` (``app.colour_modes``): a title and
swatch rows, with a log scalar bar above them for a continuous scale.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonCore import vtkLookupTable
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import vtkRenderer, vtkTextActor

from app.colour_modes import Legend
from app.jaw_geometry import viewport_rect
from app.palette import viridis


class JawLegend:
    """The legend's props in ``renderer``; ``configure`` redraws it for a colour mode and classes."""

    def __init__(self, renderer: vtkRenderer) -> None:
        self.legend_renderer = renderer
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

    def configure(self, legend: Legend) -> None:
        """Show ``legend`` (a colour mode's, ``app.colour_modes``) in place of what was there."""
        for a in self._legend_items:
            self.legend_renderer.RemoveViewProp(a)
        self._legend_items = []
        self._legend_title(legend.title, 0.95)
        if legend.log_scale is None:
            self.scalar_bar.SetVisibility(False)
            self._legend_rows(legend.rows, top=0.88, bottom=0.04)
        else:
            self.scalar_bar.SetVisibility(True)
            self.scalar_bar.SetLookupTable(_log_viridis(*legend.log_scale))
            self.scalar_bar.SetTitle("")
            self.scalar_bar.SetLabelFormat(legend.label_format)
            self.scalar_bar.DrawAnnotationsOff()
            self.scalar_bar.SetMaximumNumberOfColors(256)
            self._legend_rows(legend.rows, top=0.30, bottom=0.04)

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
            sw = viewport_rect(0.06, y0, 0.26, y1)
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


def _log_viridis(lo: float, hi: float) -> vtkLookupTable:
    """A 256-colour viridis lookup table on a log scale from ``lo`` to ``hi``."""
    lut = vtkLookupTable()
    lut.SetScaleToLog10()
    lut.SetRange(lo, hi)
    lut.SetNumberOfTableValues(256)
    for i, (r, g, b) in enumerate(viridis(np.linspace(0, 1, 256))):
        lut.SetTableValue(i, r, g, b, 1.0)
    lut.Build()
    return lut
