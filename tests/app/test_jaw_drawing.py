"""What the jaw view draws again and what it keeps: the picture is the same as a full redraw.

The legend's pixels stay in VTK's framebuffer between renders and its renderer
draws only when they may have changed (a new legend, a new size, the "no data"
sheet over it). Each test compares the kept picture with one where every
renderer drew.
"""

from __future__ import annotations

import numpy as np

from app.window import image_array


def _full_redraw(view) -> np.ndarray:
    view._legend_drawn = None  # what the view does when it cannot know: draw everything
    return image_array(view.grab_image())


def _live_window(make_window, fake_backend, qtbot):
    w = make_window(fake_backend, source="sim:fake")
    qtbot.waitUntil(lambda: w.session is not None and w.session.live and not w.view.no_data_shown, timeout=3000)
    w.timer.stop()  # the test draws by hand
    return w


def test_unchanged_legend_is_not_drawn_and_stays_in_the_picture(make_window, fake_backend, qtbot):
    w = _live_window(make_window, fake_backend, qtbot)
    v = w.view
    full = _full_redraw(v)
    v.show_map(w.session.latest)
    kept = image_array(v.grab_image())
    assert not v.legend_renderer.GetDraw(), "the legend drew again with nothing new in it"
    assert np.array_equal(kept, full)


def test_new_legend_and_the_sheet_going_away_are_drawn(make_window, fake_backend, qtbot):
    w = _live_window(make_window, fake_backend, qtbot)
    v = w.view
    before = image_array(v.grab_image())
    w.parameters.set("colour_mode", "modulus")
    modulus = image_array(v.grab_image())
    assert not np.array_equal(modulus, before), "the legend did not change with the colour mode"
    assert np.array_equal(modulus, _full_redraw(v))
    w.parameters.set("colour_mode", "class")
    tmap = w.session.latest
    v.show_map(None, "no data: sensor stalled")
    sheet = image_array(v.grab_image())
    assert np.array_equal(sheet, _full_redraw(v)), "the sheet blended over a kept legend twice"
    v.show_map(tmap)
    after = image_array(v.grab_image())
    assert np.array_equal(after, _full_redraw(v)), "the sheet stayed over the legend"
    assert np.array_equal(after, before)


def test_unchanged_colours_and_heights_leave_the_drawing_alone():
    """A map that colours and lifts the taxels as the last one did modifies no VTK input (a
    modified one is rebuilt: every glyph, or the 64x64 face's whole texture); a new one does."""
    from app.jaw_taxels import GlyphTaxels, taxel_array
    from app.palette import taxel_table

    table = taxel_table(3)
    for rows, cols in ((16, 8), (64, 64)):
        g = taxel_array(rows, cols, 2.5)
        n = rows * cols
        rgb = table[np.arange(n) % 3]
        g.set_colours(rgb)
        g.set_protrusion(np.linspace(0, 1, n))
        inputs = ([a.GetMapper().GetInput() for a in g.actors] if isinstance(g, GlyphTaxels)
                  else [g.actors[0].GetTexture().GetInput()])
        before = [i.GetMTime() for i in inputs]
        g.set_colours(rgb.copy())
        g.set_protrusion(np.linspace(0, 1, n))
        assert [i.GetMTime() for i in inputs] == before, (rows, cols)
        g.set_colours(table[(np.arange(n) + 1) % 3])
        assert all(i.GetMTime() > b for i, b in zip(inputs, before, strict=True)), (rows, cols)
