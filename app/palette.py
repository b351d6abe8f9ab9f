"""Colours of the jaw view: a discrete class palette and the flag colours.

Classes run soft -> hard along viridis (monotone in lightness, so they stay
ordered for every kind of colour vision and in greyscale), sampled away from its
ends so that the flag colours (black, white, grey) and the "no data" overlay
never look like a class. Qt- and VTK-free so it can be tested alone.
"""

from __future__ import annotations

import numpy as np

from feedback.types import Flag

# viridis control points (t, r, g, b), from the published colormap
_VIRIDIS = np.array([
    [0.00, 0.267, 0.005, 0.329],
    [0.13, 0.283, 0.141, 0.458],
    [0.25, 0.231, 0.322, 0.546],
    [0.38, 0.173, 0.449, 0.558],
    [0.50, 0.128, 0.567, 0.551],
    [0.63, 0.153, 0.681, 0.506],
    [0.75, 0.369, 0.789, 0.383],
    [0.88, 0.678, 0.864, 0.190],
    [1.00, 0.993, 0.906, 0.144],
])

MODULUS_RANGE_KPA = (1.0, 1000.0)  # colour by modulus: viridis on a log scale over this range
NO_READING_RGB = (0.62, 0.62, 0.62)
SOFTER_RGB = (0.97, 0.97, 0.97)
STIFFER_RGB = (0.05, 0.05, 0.05)
NO_DATA_RGB = (0.30, 0.30, 0.33)
# the pair a screenshot comparison needs: flag -> colour
FLAG_RGB = {
    Flag.NO_READING: NO_READING_RGB,
    Flag.SOFTER_THAN_MEASURABLE: SOFTER_RGB,
    Flag.STIFFER_THAN_MEASURABLE: STIFFER_RGB,
}


def viridis(t: np.ndarray) -> np.ndarray:
    """viridis at t in [0, 1] as float RGB (..., 3)."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, 1.0)
    return np.stack([np.interp(t, _VIRIDIS[:, 0], _VIRIDIS[:, k]) for k in (1, 2, 3)], axis=-1)


def class_colours(n_classes: int) -> np.ndarray:
    """(n_classes, 3) float RGB, soft first."""
    if n_classes < 1:
        raise ValueError(f"n_classes must be at least 1, got {n_classes}")
    if n_classes == 1:
        return viridis(np.array([0.5]))
    return viridis(np.linspace(0.12, 0.92, n_classes))


def taxel_table(n_classes: int) -> np.ndarray:
    """uint8 RGB table indexed by ``colour_index``: classes, then the three flags, then no data."""
    rgb = np.vstack([class_colours(n_classes), NO_READING_RGB, SOFTER_RGB, STIFFER_RGB, NO_DATA_RGB])
    return np.round(rgb * 255).astype(np.uint8)


def colour_index(class_index: np.ndarray, flag: np.ndarray, n_classes: int) -> np.ndarray:
    """Row of ``taxel_table`` for each taxel: its class if the flag is OK, else its flag's row."""
    class_index = np.asarray(class_index)
    flag = np.asarray(flag)
    idx = np.clip(class_index, 0, n_classes - 1).astype(np.intp)
    idx = np.where(flag == Flag.NO_READING, n_classes, idx)
    idx = np.where(flag == Flag.SOFTER_THAN_MEASURABLE, n_classes + 1, idx)
    idx = np.where(flag == Flag.STIFFER_THAN_MEASURABLE, n_classes + 2, idx)
    bad = (flag == Flag.OK) & (class_index < 0)
    return np.where(bad, n_classes, idx)


def no_data_index(n_classes: int) -> int:
    return n_classes + 3
