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


@pytest.mark.parametrize("name", list(COLOUR_MODES))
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


@pytest.mark.parametrize("name", list(COLOUR_MODES))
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
