"""The jaw view draws every array shape taxel by taxel: each taxel's colour where the view says it is.

A known map whose class changes from each taxel to its neighbours along both
axes ((row + 2 col) mod 3), on shapes that take both drawings (3D glyphs up to
512 taxels, the face image beyond) and both orientations: a transposed or
shifted texture, a glyph given another taxel's colour, or a shape the view does
not follow would put a wrong colour under some taxel.
"""

from __future__ import annotations

import numpy as np
import pytest
from fakes import FakeBackend, FakeSource

from app.palette import taxel_table
from app.window import image_array
from devices.types import DeviceInfo


def checker_counts(info: DeviceInfo) -> np.ndarray:
    """The fake pipeline's frame: class (row + 2 col) mod 3 on channel 0, a force on channel 1."""
    r, c = np.meshgrid(np.arange(info.rows), np.arange(info.cols), indexing="ij")
    return np.stack([(r + 2 * c) % 3, np.full_like(r, 100)], axis=-1).astype(np.int16)


class ShapeBackend(FakeBackend):
    """The fake backend whose simulated source is an array of the given shape."""

    def __init__(self, info: DeviceInfo):
        super().__init__()
        self.info = info

    def open(self, spec):
        from app.backend import Opened
        from app.sources import KINDS

        op = Opened(KINDS["sim"], FakeSource(self.info, frame=checker_counts(self.info)), "simulated shape")
        self.opened.append(op)
        return op


@pytest.mark.parametrize("rows, cols", [(3, 7), (1, 64), (64, 9), (64, 64)])
def test_every_taxel_of_a_shape_is_drawn_in_its_own_colour(make_window, qtbot, rows, cols):
    info = DeviceInfo(rows=rows, cols=cols, sample_rate_hz=1000.0, volts_per_count=(1e-4, 1e-4),
                      pitch_mm=1.0, device_id=f"shape-{rows}x{cols}")
    w = make_window(ShapeBackend(info), source="sim:shape")
    w.resize(1280, 800)
    w.parameters.set("colour_mode", "class")
    w.view.set_camera("top")
    qtbot.waitUntil(lambda: w.session is not None and w.session.live and not w.view.no_data_shown, timeout=5000)
    img = image_array(w.view.grab_image())
    table = taxel_table(3).astype(int)
    ratio = w.view.vtk_widget.devicePixelRatioF()
    code = checker_counts(info)[..., 0]
    rng = np.random.default_rng(rows * 100 + cols)
    taxels = {(0, 0), (rows - 1, cols - 1), (0, cols - 1), (rows - 1, 0)}
    taxels |= {(int(r), int(c)) for r, c in zip(rng.integers(0, rows, 12), rng.integers(0, cols, 12), strict=True)}
    wrong = []
    for r, c in sorted(taxels):
        p = w.view.taxel_display_position(r, c)
        px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
        want = table[code[r, c]]
        if np.abs(px - want).max() >= 60:
            wrong.append(((r, c), px.tolist(), want.tolist()))
    assert not wrong, wrong
