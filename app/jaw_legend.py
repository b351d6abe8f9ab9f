"""The jaw view's legend: what each colour means, in the renderer right of the jaw.

Class mode: a swatch and a label per class and flag. Modulus mode: a log scalar
bar (kPa) above the three flag swatches. Both always name their units.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonCore import vtkLookupTable
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import vtkRenderer, vtkTextActor

from app.jaw_geometry import viewport_rect
from app.palette import MODULUS_RANGE_KPA, taxel_table, viridis
from feedback.types import Flag


class JawLegend:
    """The legend's props in ``renderer``; ``configure`` redraws it for a colour mode and classes."""

    def __init__(self, renderer: vtkRenderer) -> None:
        self.legend_renderer = renderer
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

    def configure(self, colour_mode: str, class_names: list[str], class_ranges: list[str]) -> None:
        """Redraw the legend for ``colour_mode`` with these classes (names and modulus ranges)."""
        for a in self._legend_items:
            self.legend_renderer.RemoveViewProp(a)
        self._legend_items = []
        n = len(class_names)
        table = taxel_table(n)
        flags = [(table[n + k], f.text.replace(" than ", " than\n")) for k, f in enumerate(
            (Flag.NO_READING, Flag.SOFTER_THAN_MEASURABLE, Flag.STIFFER_THAN_MEASURABLE))]
        if colour_mode == "class":
            self.scalar_bar.SetVisibility(False)
            rows = [(table[i], f"{name}\n{rng}" if rng else name)
                    for i, (name, rng) in enumerate(zip(class_names, class_ranges, strict=True))]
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
