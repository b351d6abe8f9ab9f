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


def test_a_map_that_looks_as_the_one_on_screen_is_shown_without_a_render(make_window, fake_backend, qtbot):
    """The view renders only a map that changes the picture; one that colours, lifts and outlines
    every taxel as the one on screen does is on screen already. Each picture it keeps is the one a
    full redraw of the newest map makes: a change that did not count as one would leave the last
    picture up (the stale taxel below, the sheet's old text)."""
    import dataclasses

    from app.jaw_view import JawView

    w = _live_window(make_window, fake_backend, qtbot)
    v = w.view
    tmap = w.session.latest
    v.show_map(tmap)
    v.render()
    n = JawView.renders
    same = dataclasses.replace(tmap, t_s=tmap.t_s + 0.025, grasp_force_n=tmap.grasp_force_n + 0.01,
                               total_force_n=tmap.total_force_n * 1.01)  # other readings, the same picture
    v.show_map(same)
    assert v.up_to_date and v.render() is False and JawView.renders == n
    classes = np.asarray(tmap.class_index).copy()
    classes.flat[0] = (classes.flat[0] + 1) % len(v.class_names)
    one_taxel = dataclasses.replace(tmap, class_index=classes)
    v.show_map(one_taxel)
    assert not v.up_to_date and v.render() is True and JawView.renders == n + 1
    assert np.array_equal(image_array(v.grab_image()), _full_redraw(v))
    protruding = dataclasses.replace(one_taxel, tooth_protrusion=np.clip(tmap.tooth_protrusion + 0.3, 0, 1))
    v.show_map(protruding)
    assert not v.up_to_date
    v.render()
    shown = image_array(v.grab_image())
    v.show_map(tmap)
    assert v.render() is True  # back to the first picture: a render, not the kept one
    assert not np.array_equal(image_array(v.grab_image()), shown)
    v.show_map(None, "no data: sensor stalled")
    assert v.render() is True
    v.show_map(None, "no data: sensor stalled")
    assert v.up_to_date
    v.show_map(None, "no data: source stopped")
    assert not v.up_to_date  # the sheet's text changed
    v.render()
    assert np.array_equal(image_array(v.grab_image()), _full_redraw(v))


def test_the_window_counts_a_map_shown_without_a_render(make_window, fake_backend, qtbot, monkeypatch):
    """The tick notes a new map as shown (its arrival-to-pixels latency, the view's rate) whether it
    drew it or the picture on screen already was that map's; not while the view is hidden."""
    w = _live_window(make_window, fake_backend, qtbot)
    s = w.session
    noted = []
    monkeypatch.setattr(s, "note_rendered", lambda: noted.append(w.view.up_to_date))
    monkeypatch.setattr(s, "poll", lambda *a: True)  # a new map each tick: the same one
    w.tick()
    w.tick()
    assert noted == [True, True]
    w.view.hide()
    w.tick()
    assert noted == [True, True]


def test_a_cylinder_follows_its_reading_within_the_deadband():
    """Heights move when a reading moves by more than PROTRUSION_DEADBAND (or drops to none),
    so a held grasp's noise (0.001 rms) does not make every map a new picture; the drawn
    height is never further than the deadband from the reading."""
    from app.jaw_geometry import MAX_PROTRUSION, RING_HEIGHT
    from app.jaw_taxels import PROTRUSION_DEADBAND, GlyphTaxels

    g = GlyphTaxels(16, 8, 2.5)
    rng = np.random.default_rng(1)
    level = rng.uniform(0.2, 0.9, 128)
    assert g.set_protrusion(level)
    drawn = g.top_heights()
    for _ in range(50):  # a held grasp: the readings' noise
        assert not g.set_protrusion(level + rng.normal(0, 0.001, 128))
    assert np.array_equal(g.top_heights(), drawn)
    reading = level.copy()
    for step in range(200):  # a slow drift, one taxel jumping, then all released
        reading += 0.0007
        if step == 100:
            reading[5] += 0.2
        g.set_protrusion(reading)
        shown = g.top_heights() / g.pitch - RING_HEIGHT
        assert np.all(np.abs(shown - MAX_PROTRUSION * np.clip(reading, 0, 1))
                      <= MAX_PROTRUSION * PROTRUSION_DEADBAND + 1e-12)
    assert g.set_protrusion(np.zeros(128))
    assert np.array_equal(g.top_heights(), np.full(128, RING_HEIGHT * g.pitch))
    low = np.zeros(128)
    low[7] = PROTRUSION_DEADBAND / 2  # a lift within the deadband of none...
    g.set_protrusion(np.full(128, 0.5))
    g.set_protrusion(low)
    assert g.top_heights()[7] > RING_HEIGHT * g.pitch
    assert g.set_protrusion(np.zeros(128))  # ...still drops to none: a released taxel lies flat
    assert np.array_equal(g.top_heights(), np.full(128, RING_HEIGHT * g.pitch))
