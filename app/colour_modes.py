"""Colour modes of the jaw view: one small class each, in one registry (Qt- and VTK-free).

A mode turns a ``TactileMap`` into one uint8 RGB colour per taxel and says what
its legend shows (a title, swatch rows and, for a continuous scale, the range
of a log colour bar). The jaw view, the legend, the window's settings and the
command line's ``--colour`` all read ``COLOUR_MODES``; a new mode is one class
here, and an unknown name is an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from app.palette import FLAG_RGB, MODULUS_RANGE_KPA, colour_index, faded, taxel_table, viridis
from devices.errors import InvalidValueError
from feedback.types import Flag, TactileMap

LEGEND_FLAGS = (Flag.NO_READING, Flag.LIGHT_LOAD, Flag.SOFTER_THAN_MEASURABLE, Flag.STIFFER_THAN_MEASURABLE)
_LEGEND_TEXT = {Flag.LIGHT_LOAD: "touched, too\nlittle load"}


@dataclass(frozen=True)
class Legend:
    """What a legend shows: a title, (uint8 RGB, label) swatches, an optional log scale (lo, hi)."""

    title: str
    rows: tuple[tuple[np.ndarray, str], ...]
    log_scale: tuple[float, float] | None = None
    label_format: str = "%.0f"  # the scale's numbers (printf)


class ColourMode:
    """Base of the colour modes: ``name`` (settings, ``--colour``) and ``label`` (the window's list)."""

    name: ClassVar[str]
    label: ClassVar[str]
    # shows the force ratio's readings (their flags in the flags' colours, held ones faded); the pressure
    # contrast is another channel: a taxel with no ratio reading may have a contrast, and none is held
    shows_readings: ClassVar[bool] = True

    def taxel_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        """uint8 RGB ``(rows * cols, 3)`` of a live map."""
        raise NotImplementedError

    def shown_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        """What the jaw shows: ``taxel_rgb``, with held readings (a static grasp) faded."""
        rgb = self.taxel_rgb(tmap, n_classes)
        if tmap.held is not None:
            held = np.asarray(tmap.held, dtype=bool).ravel()
            rgb[held] = faded(rgb[held])
        return rgb

    def legend(self, class_names: list[str], class_ranges: list[str]) -> Legend:
        raise NotImplementedError


VIEW_BACKGROUND_RGB = np.array([43, 46, 56], np.uint8)  # the view's own: a legend row in it is a note, not a colour


def _flag_rows(n_classes: int) -> tuple[tuple[np.ndarray, str], ...]:
    """The flags' swatches, and a note (in the view's background, no colour of its own) for held readings:
    a held reading keeps its colour, faded, so no one swatch can stand for it."""
    rows = tuple((np.round(np.array(FLAG_RGB[f]) * 255).astype(np.uint8),
                  _LEGEND_TEXT.get(f, f.text.replace(" than ", " than\n"))) for f in LEGEND_FLAGS)
    return rows + ((VIEW_BACKGROUND_RGB, "held: its\ncolour faded"),)


SURFACE_NOTE = "senses the\nsurface (force\nratio, top\n~0.2 mm)"
BELOW_NOTE = "senses what\nlies below\n(total force\nover uniform\ntissue's)"


class ClassColours(ColourMode):
    """Each taxel in its softness class's colour; flags in theirs."""

    name = "class"
    label = "softness class"

    def taxel_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        return taxel_table(n_classes)[colour_index(tmap.class_index, tmap.flag, n_classes).ravel()]

    def legend(self, class_names: list[str], class_ranges: list[str]) -> Legend:
        table = taxel_table(len(class_names))
        rows = tuple((table[i], f"{name}\n{rng}" if rng else name)
                     for i, (name, rng) in enumerate(zip(class_names, class_ranges, strict=True)))
        return Legend("softness class", rows + _flag_rows(len(class_names)) + ((VIEW_BACKGROUND_RGB, SURFACE_NOTE),))


class ModulusColours(ColourMode):
    """The modulus estimate on a log viridis scale over ``RANGE_KPA``; flags in their colours."""

    name = "modulus"
    label = "modulus (log kPa)"
    RANGE_KPA = MODULUS_RANGE_KPA

    def taxel_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        flag = np.asarray(tmap.flag).ravel()
        mod = np.asarray(tmap.modulus_kpa, float).ravel()
        rgb = np.zeros((mod.size, 3), np.uint8)
        ok = (flag == Flag.OK) & np.isfinite(mod) & (mod > 0)
        if ok.any():
            lo, hi = np.log10(self.RANGE_KPA)
            t = np.clip((np.log10(mod[ok]) - lo) / (hi - lo), 0, 1)
            rgb[ok] = np.round(viridis(t) * 255).astype(np.uint8)
        for f, colour in FLAG_RGB.items():
            rgb[flag == f] = np.round(np.array(colour) * 255).astype(np.uint8)
        rgb[(flag == Flag.OK) & ~ok] = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        return rgb

    def legend(self, class_names: list[str], class_ranges: list[str]) -> Legend:
        # under a scale there is room for the flags and one note: the title says what the channel senses
        return Legend("surface, kPa", _flag_rows(len(class_names)), log_scale=self.RANGE_KPA)


class ContrastColours(ColourMode):
    """The pressure contrast (``TactileMap.pressure_contrast``: a taxel's total force over what uniform tissue
    would give there) on a log viridis scale over ``RANGE``: what lies below the surface the ratio reads.
    Taxels without a reference (out of contact, too little of the face touching) in the no-reading grey."""

    name = "contrast"
    label = "pressure contrast (below)"
    shows_readings = False
    RANGE = (0.5, 3.0)  # x uniform tissue's: uniform tissue sits at 1, a lump 2 mm down about 1.5-2

    def taxel_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        c = tmap.pressure_contrast
        c = np.full(np.shape(tmap.flag), np.nan) if c is None else np.asarray(c, float)
        c = c.ravel()
        rgb = np.empty((c.size, 3), np.uint8)
        rgb[:] = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        ok = np.isfinite(c) & (c > 0)
        if ok.any():
            lo, hi = np.log10(self.RANGE)
            t = np.clip((np.log10(c[ok]) - lo) / (hi - lo), 0, 1)
            rgb[ok] = np.round(viridis(t) * 255).astype(np.uint8)
        return rgb

    def shown_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        return self.taxel_rgb(tmap, n_classes)  # the contrast is of this hop's forces: nothing is held

    def legend(self, class_names: list[str], class_ranges: list[str]) -> Legend:
        grey = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        return Legend("pressure: below", ((grey, "no reference\n(no contact)"), (VIEW_BACKGROUND_RGB, BELOW_NOTE)),
                      log_scale=self.RANGE, label_format="%.1f")


class PressureColours(ColourMode):
    """A force-only sensor's picture: each taxel in contact by its pressure (force over pitch squared) on a
    log viridis scale over ``RANGE_KPA``; the others the no-reading grey. Every force-only map is shown so,
    whatever mode is chosen: a class or a modulus is what such a sensor never measures."""

    name = "pressure"
    label = "pressure (force-only sensor)"
    RANGE_KPA = (1.0, 1000.0)  # 1 mN to 1 N on a 1 mm^2 taxel

    def taxel_rgb(self, tmap: TactileMap, n_classes: int) -> np.ndarray:
        pressure = np.asarray(tmap.pressure_kpa, float).ravel()
        touching = np.asarray(tmap.contact, bool).ravel() & np.isfinite(pressure) & (pressure > 0)
        rgb = np.empty((pressure.size, 3), np.uint8)
        rgb[:] = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        if touching.any():
            lo, hi = np.log10(self.RANGE_KPA)
            t = np.clip((np.log10(pressure[touching]) - lo) / (hi - lo), 0, 1)
            rgb[touching] = np.round(viridis(t) * 255).astype(np.uint8)
        return rgb

    def legend(self, class_names: list[str], class_ranges: list[str]) -> Legend:
        grey = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
        return Legend("pressure, kPa", ((grey, "no contact"),
                                        (VIEW_BACKGROUND_RGB, "force only:\nthis sensor\nmeasures no\nstiffness")),
                      log_scale=self.RANGE_KPA)


COLOUR_MODES: dict[str, ColourMode] = {m.name: m for m in (ClassColours(), ModulusColours(), ContrastColours())}
FORCE_ONLY_COLOURS = PressureColours()


def colours_for(tmap: TactileMap | None, chosen: ColourMode) -> ColourMode:
    """The colours a map is shown in: the chosen mode's, or a force-only sensor's pressure picture."""
    return FORCE_ONLY_COLOURS if tmap is not None and tmap.force_only else chosen


def colour_mode(name: str) -> ColourMode:
    """The registered colour mode ``name``; any other name is an error naming the modes there are."""
    try:
        return COLOUR_MODES[name]
    except KeyError:
        raise InvalidValueError(
            f"colour mode must be one of {', '.join(COLOUR_MODES)}, got {name!r}") from None
