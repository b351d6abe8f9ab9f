"""Held readings on a static grasp, and 'in contact, too little load to read' against 'no reading'."""

import numpy as np
import pytest

from feedback.pipeline import Pipeline
from feedback.types import Flag
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom, parse_phantom
from sim.source import generated_block

SHEET = {"name": "sheet", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 40.0}


def maps_of(phantom, profile, frames, position=(30.0, 15.0)):
    sim = TissueSimulator(phantom, profile=profile, position_mm=position)
    return Pipeline().process(generated_block(sim, sim.generate(frames), 0, 0.0))


def test_a_static_grasp_holds_its_last_reading_until_the_jaw_lets_go():
    # close in 0.3 s, hold 5 s without vibration, release: the films forget the squeeze
    profile = GraspProfile(target_force_n=6.0, vibration_n=0.0, open_s=0.2, close_s=0.3, hold_s=5.0,
                           release_s=0.3, repeat=False)
    maps = maps_of(parse_phantom(SHEET), profile, 6500)
    fresh = np.array([bool(((np.asarray(m.flag) == Flag.OK) & ~np.asarray(m.held)).any()) for m in maps])
    held = np.array([bool(np.asarray(m.held).all()) for m in maps])
    t = np.array([m.t_s for m in maps])
    assert fresh[(t > 0.5) & (t < 0.8)].all()  # the squeeze reads
    hold = (t > 2.0) & (t < 5.4)
    assert not fresh[hold].any() and held[hold].all()  # a static load gives no window: held instead
    m = maps[int(np.flatnonzero(t > 5.0)[0])]
    assert np.nanmedian(m.modulus_kpa) == pytest.approx(40.0, rel=0.1)  # the last reading, still shown
    assert (np.asarray(m.flag) == Flag.OK).all() and np.isfinite(m.modulus_lo_kpa).all()
    ages = np.array([np.nanmedian(x.held_age_s) for x in maps if np.asarray(x.held).any()])
    assert np.all(np.diff(ages) > -1e-9) and ages[-1] > 4.0  # the age grows while it holds
    after = [x for x in maps if x.t_s > 6.2]
    assert after and not any(np.asarray(x.held).any() for x in after)  # contact lost: nothing held
    assert all(np.isnan(x.modulus_kpa).all() for x in after)


def test_fat_beside_an_artery_is_touched_too_lightly_to_read_and_air_is_not_touched():
    # force control: the 40-60 kPa vessel takes the grasp, the 3 kPa fat beside it carries ~13 mN a
    # taxel (far above the films' noise, below the 20 mN contact gate and the dynamic gate)
    maps = maps_of(load_phantom("artery-under-fat"), GraspProfile(), 2500)
    flag = np.asarray(maps[-20].flag)  # in the hold
    # rows 0-3: fat, away from the vessel across rows 6-11; only its taxels on the jaw's rim, where
    # the tissue beyond the jaw loads the rim, may carry enough to read
    assert (flag[1:4, 1:-1] == Flag.LIGHT_LOAD).all()
    assert (flag[7:11] == Flag.OK).all()  # the vessel reads
    assert Flag.LIGHT_LOAD.text == "in contact, too little load to read"
    # over the tissue's edge (y = 0): the 3 columns off the tissue are touched by nothing
    edge = maps_of(load_phantom("artery-under-fat"), GraspProfile(), 2500, position=(30.0, 0.5))
    flag = np.asarray(edge[-20].flag)
    assert (flag[:, :3] == Flag.NO_READING).all() and (flag[:, 4:] != Flag.NO_READING).all()


def _hold_reference(state, fresh, gate, touching):
    """The held-readings step as it was first written (one take_along_axis per reading): the reference."""
    k = gate.shape[0]
    row = np.arange(k + 1).reshape(-1, 1, 1)
    have = np.concatenate([state["has"][None], gate & touching])
    touch = np.concatenate([state["has"][None], touching])
    since = np.maximum.accumulate(np.where(~touch, row, -1), axis=0)
    last = np.maximum.accumulate(np.where(have, row, -1), axis=0)
    kept = (last > since) & (last >= 0)
    held = (kept & ~have & touch)[1:]
    src = np.maximum(last, 0)
    out = []
    for i in range(fresh.shape[0]):
        both = np.concatenate([state["last"][i][None], fresh[i]])
        value = np.take_along_axis(both, src, axis=0)
        out.append(np.where(np.concatenate([np.zeros_like(held[:1]), held]), value, both)[1:])
        state["last"][i] = np.where(kept[-1], value[-1], np.nan)
    state["has"] = kept[-1]
    return np.stack(out), held


@pytest.mark.parametrize("shape", [(4, 3), (20, 20)])  # short rows at once, long ones row by row
def test_held_readings_equal_the_reference_however_the_hops_come(shape):
    from feedback.map_readings import _KEPT, _T, ReadingStage
    from feedback.thickness import ThicknessTracker

    rng = np.random.default_rng(sum(shape))
    stage = ReadingStage(None, None, ThicknessTracker(3.0, 1.0), None, shape)
    state = {"has": np.zeros(shape, dtype=bool), "last": np.full((len(_KEPT), *shape), np.nan)}
    t0 = 0.0
    for _ in range(60):
        k = int(rng.integers(1, 25))
        p_touch, p_gate = rng.choice([0.0, 0.5, 0.95, 1.0]), rng.choice([0.0, 0.3, 1.0])
        touching = rng.random((k, *shape)) < p_touch
        gate = rng.random((k, *shape)) < p_gate
        fresh = rng.normal(size=(len(_KEPT), k, *shape))
        fresh[_T] = t0 + 0.025 * np.arange(1, k + 1)[:, None, None]
        t0 = fresh[_T, -1, 0, 0]
        both = np.concatenate([stage._last[:, None], fresh], axis=1)
        out, held, age = stage._hold(both, gate, touching)
        want, want_held = _hold_reference(state, fresh, gate, touching)
        np.testing.assert_array_equal(held, want_held)
        np.testing.assert_array_equal(out, want)
        np.testing.assert_array_equal(stage._last, state["last"])
        np.testing.assert_array_equal(stage._has, state["has"])
        np.testing.assert_array_equal(age, np.where(held, fresh[_T] - want[_T], np.nan))
