"""Colours of the jaw view: a discrete class palette and the flag colours.

Classes run soft -> hard along viridis (monotone in lightness, so they stay
ordered for every kind of colour vision and in greyscale), sampled away from its
ends so that the flag colours (black, white, grey) and the "no data" overlay
never look like a class. Qt- and VTK-free so it can be tested alone.
"""

from __future__ import annotations

import functools

import numpy as np
from matplotlib import colormaps

from feedback.types import Flag

MODULUS_RANGE_KPA = (1.0, 1000.0)  # colour by modulus: viridis on a log scale over this range
NO_READING_RGB = (0.62, 0.62, 0.62)
SOFTER_RGB = (0.97, 0.97, 0.97)
STIFFER_RGB = (0.05, 0.05, 0.05)
NO_DATA_RGB = (0.30, 0.30, 0.33)
LIGHT_LOAD_RGB = (0.80, 0.71, 0.55)  # tan: touched, too lightly to read (not in viridis, not a grey)
HELD_MIX = 0.45  # a held reading's colour mixed this far towards HELD_RGB: the same hue, faded
HELD_RGB = (0.5, 0.5, 0.5)
# the pair a screenshot comparison needs: flag -> colour
FLAG_RGB = {
    Flag.NO_READING: NO_READING_RGB,
    Flag.SOFTER_THAN_MEASURABLE: SOFTER_RGB,
    Flag.STIFFER_THAN_MEASURABLE: STIFFER_RGB,
    Flag.LIGHT_LOAD: LIGHT_LOAD_RGB,
    Flag.SENSOR_FAULT: NO_DATA_RGB,  # masked: no reading of its own, hatched over (app/jaw_alerts.py)
}


def viridis(t: np.ndarray) -> np.ndarray:
    """viridis (matplotlib's table) at t in [0, 1] as float RGB (..., 3)."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, 1.0)
    return colormaps["viridis"](t)[..., :3]


def class_colours(n_classes: int) -> np.ndarray:
    """(n_classes, 3) float RGB, soft first."""
    if n_classes < 1:
        raise ValueError(f"n_classes must be at least 1, got {n_classes}")
    if n_classes == 1:
        return viridis(np.array([0.5]))
    return viridis(np.linspace(0.12, 0.92, n_classes))


@functools.lru_cache(maxsize=8)
def taxel_table(n_classes: int) -> np.ndarray:
    """uint8 RGB table indexed by ``colour_index``: classes, three flags, no data, then light load (read-only)."""
    rgb = np.vstack([class_colours(n_classes), NO_READING_RGB, SOFTER_RGB, STIFFER_RGB, NO_DATA_RGB,
                     LIGHT_LOAD_RGB])
    table = np.round(rgb * 255).astype(np.uint8)
    table.flags.writeable = False
    return table


def faded(rgb: np.ndarray) -> np.ndarray:
    """uint8 RGB of held readings: their colour mixed towards grey, so a held taxel reads as its
    class (or modulus) but plainly not a fresh reading."""
    mixed = (1.0 - HELD_MIX) * np.asarray(rgb, dtype=float) + HELD_MIX * 255.0 * np.asarray(HELD_RGB)
    return np.round(mixed).astype(np.uint8)


def colour_index(class_index: np.ndarray, flag: np.ndarray, n_classes: int) -> np.ndarray:
    """Row of ``taxel_table`` for each taxel: its class if the flag is OK, else its flag's row."""
    class_index = np.asarray(class_index)
    flag = np.asarray(flag)
    idx = np.clip(class_index, 0, n_classes - 1).astype(np.intp)
    idx = np.where(flag == Flag.NO_READING, n_classes, idx)
    idx = np.where(flag == Flag.SOFTER_THAN_MEASURABLE, n_classes + 1, idx)
    idx = np.where(flag == Flag.STIFFER_THAN_MEASURABLE, n_classes + 2, idx)
    idx = np.where(flag == Flag.LIGHT_LOAD, n_classes + 4, idx)
    idx = np.where(flag == Flag.SENSOR_FAULT, n_classes + 3, idx)
    bad = (flag == Flag.OK) & (class_index < 0)
    return np.where(bad, n_classes, idx)


def no_data_index(n_classes: int) -> int:
    return n_classes + 3
