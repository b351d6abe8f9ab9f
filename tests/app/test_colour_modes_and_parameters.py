"""Colour modes and settings without Qt: the registries, their errors, persistence and observers."""

from __future__ import annotations

import numpy as np
import pytest
from fakes import INFO, FakePipeline, pattern_counts

from app.choices import COLOUR_MODE_NAMES
from app.colour_modes import COLOUR_MODES, colour_mode
from app.palette import FLAG_RGB, taxel_table
from app.parameters import PARAMETERS, Parameters
from devices.errors import InvalidValueError
from devices.types import FrameBlock
from feedback.types import Flag


def fake_map():
    n = 1
    counts = pattern_counts()[None]
    seq = np.zeros(n, np.uint32)
    return FakePipeline(INFO).process(FrameBlock(INFO, counts, seq, seq.astype(np.uint64), np.zeros(n)))[0]


def test_colour_mode_names_for_the_command_line_are_the_registry():
    assert tuple(COLOUR_MODES) == COLOUR_MODE_NAMES


def test_unknown_colour_mode_is_an_error():
    with pytest.raises(InvalidValueError, match="class, modulus"):
        colour_mode("rainbow")


READING_MODES = [name for name, mode in COLOUR_MODES.items() if mode.shows_readings]


@pytest.mark.parametrize("name", READING_MODES)
def test_every_colour_mode_colours_flags_as_flags(name):
    tmap = fake_map()
    rgb = COLOUR_MODES[name].taxel_rgb(tmap, 3)
    assert rgb.shape == (INFO.rows * INFO.cols, 3) and rgb.dtype == np.uint8
    flag = np.asarray(tmap.flag).ravel()
    for f in (Flag.NO_READING, Flag.SOFTER_THAN_MEASURABLE, Flag.STIFFER_THAN_MEASURABLE):
        want = np.round(np.array(FLAG_RGB[f]) * 255).astype(np.uint8)
        assert (rgb[flag == f] == want).all(), (name, f)
    legend = COLOUR_MODES[name].legend(["soft", "medium", "hard"], ["", "", ""])
    assert legend.title and len(legend.rows) >= 3


def test_the_contrast_mode_colours_what_lies_below_whatever_the_surface_reads():
    """Its own channel: a taxel's colour follows its pressure contrast (grey without one), not its flag;
    nothing is held (the contrast is of each hop's forces); the legend says what it senses."""
    import dataclasses

    tmap = fake_map()
    contrast = np.ones(np.shape(tmap.flag))
    contrast[3, 2] = 2.0
    contrast[0, 0] = np.nan
    mode = COLOUR_MODES["contrast"]
    assert "contrast" in [m for m in COLOUR_MODES] and not mode.shows_readings
    held = np.ones(np.shape(tmap.flag), bool)
    rgb = mode.shown_rgb(dataclasses.replace(tmap, pressure_contrast=contrast, held=held), 3)
    cols = np.shape(tmap.flag)[1]
    grey = np.round(np.array(FLAG_RGB[Flag.NO_READING]) * 255).astype(np.uint8)
    assert (rgb[0] == grey).all()
    assert not (rgb[3 * cols + 2] == rgb[1]).all()  # 2x differs from 1x
    same = np.flatnonzero(np.isfinite(contrast.ravel()) & (contrast.ravel() == 1.0))
    assert (rgb[same] == rgb[same[0]]).all()  # whatever their flags: softer, stiffer, no reading, held
    legend = mode.legend(["soft", "medium", "hard"], ["", "", ""])
    assert legend.log_scale == mode.RANGE and any("below" in label for _rgb, label in legend.rows)
    assert any("surface" in label for _rgb, label in COLOUR_MODES["class"].legend(["a"], [""]).rows)


def test_class_colours_follow_the_class_and_modulus_colours_the_modulus():
    tmap = fake_map()
    ok = np.asarray(tmap.flag).ravel() == Flag.OK
    cls = np.asarray(tmap.class_index).ravel()
    by_class = COLOUR_MODES["class"].taxel_rgb(tmap, 3)
    assert (by_class[ok] == taxel_table(3)[cls[ok]]).all()
    by_modulus = COLOUR_MODES["modulus"].taxel_rgb(tmap, 3)
    mod = np.asarray(tmap.modulus_kpa).ravel()
    soft, hard = ok & (mod == mod[ok].min()), ok & (mod == mod[ok].max())
    assert not (by_modulus[soft][0] == by_modulus[hard][0]).all()  # 10 and 1000 kPa differ


class Store(dict):
    def value(self, key, default):
        return self.get(key, default)

    def setValue(self, key, value):
        self[key] = value

    def sync(self):
        pass


def test_parameters_fall_back_check_persist_and_notify():
    store = Store(overforce_threshold_n="not a number", volume="0.25", muted="true", colour_mode="rainbow")
    p = Parameters(store)
    defaults = {q.key: q.default for q in PARAMETERS}
    assert p["overforce_threshold_n"] == defaults["overforce_threshold_n"] == 12.0  # the alert's default
    assert p["volume"] == 0.25 and p["muted"] is True and p["colour_mode"] == "class"
    seen = []
    p.observe("overforce_threshold_n", seen.append)
    p.set("overforce_threshold_n", "22")
    assert seen == [12.0, 22.0] and store["overforce_threshold_n"] == 22.0
    with pytest.raises(InvalidValueError, match="overforce_threshold_n"):
        p.set("overforce_threshold_n", 0.0)
    with pytest.raises(InvalidValueError, match="colour_mode"):
        p.set("colour_mode", "rainbow")
    assert p["overforce_threshold_n"] == 22.0 and seen == [12.0, 22.0]


@pytest.mark.parametrize("name", READING_MODES)
def test_held_readings_are_drawn_faded_and_light_load_in_its_own_colour(name):
    import dataclasses

    from app.palette import faded

    tmap = fake_map()
    held = np.zeros(np.shape(tmap.flag), bool)
    held[::2] = True
    flag = np.asarray(tmap.flag).copy()
    flag[1, :] = Flag.LIGHT_LOAD
    mode = COLOUR_MODES[name]
    plain = mode.taxel_rgb(dataclasses.replace(tmap, flag=flag), 3)
    shown = mode.shown_rgb(dataclasses.replace(tmap, flag=flag, held=held), 3)
    h = held.ravel()
    assert (shown[~h] == plain[~h]).all() and (shown[h] == faded(plain[h])).all()
    assert (shown[h] != plain[h]).any(axis=1).all()  # every held taxel looks different from a fresh one
    light = (flag.ravel() == Flag.LIGHT_LOAD) & ~h
    assert (plain[light] == np.round(np.array(FLAG_RGB[Flag.LIGHT_LOAD]) * 255)).all()
    labels = [label for _rgb, label in mode.legend(["soft", "medium", "hard"], ["", "", ""]).rows]
    assert any("too" in x and "load" in x for x in labels) and any("held" in x for x in labels)
