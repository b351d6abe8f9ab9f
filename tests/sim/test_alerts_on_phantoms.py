"""Alerts against what is physically under the jaw: phantoms written here, through the simulator and pipeline.

Uniform sheets of many moduli, discs of several contrasts and sizes, pulsing and
still bands, relaxing (Prony) tissue, the jaw's end and the tissue's edge. The
truth is the phantom: a stiff spot only where a stiffer inclusion is under the
jaw (and then on the taxel nearest its centre), a vessel only where a band pulses.
"""

from __future__ import annotations

import numpy as np
import pytest

from feedback.calibration import load_calibration
from feedback.pipeline import Pipeline
from sim import defaults
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import parse_phantom
from sim.source import generated_block
from sim.taxel_field import taxel_positions_mm

SIZE = [60.0, 30.0]
PRONY = [{"g": 0.5, "tau_s": 0.3}, {"g": 0.3, "tau_s": 2.0}]  # relaxing tissue


def phantom(modulus_kpa, thickness_mm=3.0, inclusions=(), prony=()):
    return parse_phantom({"name": "test", "thickness_mm": thickness_mm, "size_mm": SIZE,
                          "modulus_kpa": modulus_kpa, "inclusions": list(inclusions), "prony": list(prony)})


def disc(modulus_kpa, radius_mm=2.5, centre=(30.0, 15.0)):
    return {"shape": "disc", "center_mm": list(centre), "radius_mm": radius_mm, "modulus_kpa": modulus_kpa}


def band(modulus_kpa, pulse_kpa=0.0, pulse_hz=0.0, width_mm=4.0, angle_deg=80.0):
    b = {"shape": "vessel", "center_mm": [30.0, 15.0], "width_mm": width_mm, "angle_deg": angle_deg,
         "modulus_kpa": modulus_kpa}
    if pulse_kpa:
        b.update(pulse_kpa=pulse_kpa, pulse_hz=pulse_hz)
    return b


def alerts(ph, position=(30.0, 15.0), seconds=6, hold=True, seed=1):
    """Every edge: {kind: [raised Alert, ...], "kind cleared": [...]}, the simulator's frames through the pipeline."""
    profile = GraspProfile.hold_and_vibrate() if hold else GraspProfile()
    sim = TissueSimulator(ph, position_mm=position, profile=profile, seed=seed)
    pipe = Pipeline(defaults.device_config(), load_calibration())
    raised: dict[str, list] = {}
    n0 = 0
    for _ in range(seconds):
        block = generated_block(sim, sim.generate(1000), n0, n0 * 1e-3)
        n0 += 1000
        for m in pipe.process(block):
            for e in m.edges:
                assert 0.0 <= e.t_s <= n0 / 1000.0
                raised.setdefault(e.kind if e.active else f"{e.kind} cleared", []).append(e)
    return raised, sim


def nearest_taxel(sim, point):
    x, y = taxel_positions_mm(sim.info, *sim.position_mm)
    d = np.hypot(x - point[0], y - point[1])
    return tuple(int(i) for i in np.unravel_index(np.argmin(d), d.shape))


@pytest.mark.parametrize("modulus_kpa", [2.0, 6.0, 20.0, 60.0, 150.0, 500.0])
@pytest.mark.parametrize("position", [(30.0, 15.0), (4.0, 15.0), (30.0, 2.0)])  # middle, two tissue edges
def test_uniform_tissue_of_any_stiffness_never_raises_a_stiff_spot_or_a_vessel(modulus_kpa, position):
    raised, _ = alerts(phantom(modulus_kpa), position, seconds=4)
    assert "stiff_spot" not in raised and "vessel" not in raised, raised


def test_relaxing_uniform_tissue_never_raises_a_stiff_spot_either():
    for modulus_kpa in (6.0, 60.0):
        raised, _ = alerts(phantom(modulus_kpa, prony=PRONY), seconds=4, hold=False)
        assert "stiff_spot" not in raised and "vessel" not in raised, (modulus_kpa, raised)


@pytest.mark.parametrize("background_kpa, contrast, radius_mm", [
    (6.0, 10.0, 2.5), (6.0, 4.0, 1.5), (20.0, 2.5, 2.5), (20.0, 4.0, 4.0), (10.0, 4.0, 2.5)])
@pytest.mark.parametrize("position", [(30.0, 15.0), (36.0, 15.0)])  # centred, and at the jaw's end rows
def test_a_stiffer_disc_under_the_jaw_raises_a_stiff_spot_on_its_centre(background_kpa, contrast, radius_mm,
                                                                          position):
    ph = phantom(background_kpa, inclusions=[disc(background_kpa * contrast, radius_mm)])
    raised, sim = alerts(ph, position, seconds=3)
    assert "stiff_spot" in raised and "vessel" not in raised, raised
    first = raised["stiff_spot"][0]
    assert first.t_s < 1.5
    assert nearest_taxel(sim, (30.0, 15.0)) in first.taxels
    assert first.value >= 2.0 and f"{first.value:.1f}x the surrounding" in first.message


@pytest.mark.parametrize("hold", [True, False])
def test_a_stiff_inclusion_under_half_the_jaw_stays_a_stiff_spot_while_held(hold):
    """A 10x disc 8 mm across at the middle covers half the contact: its own readings must not
    become the surrounding (with the median of all as the first baseline the alarm cleared
    0.3 s after it raised, the disc still in the jaw)."""
    raised, sim = alerts(phantom(6.0, inclusions=[disc(60.0, 4.0)]), seconds=4, hold=hold)
    grasps = 1 if hold else 2  # the simulator's repeating grasps: a release clears it
    assert len(raised["stiff_spot"]) == grasps, raised
    assert len(raised.get("stiff_spot cleared", [])) <= grasps - 1, raised
    assert all(e.value >= 5.0 for e in raised["stiff_spot"]), raised
    assert nearest_taxel(sim, (30.0, 15.0)) in raised["stiff_spot"][0].taxels


def test_the_stiff_band_of_an_artery_in_fat_is_a_stiff_spot():
    """A 40 kPa band 4 mm wide across the jaw in 3 kPa fat, 5 mm thick: half the readings are the band."""
    raised, sim = alerts(phantom(3.0, thickness_mm=5.0, inclusions=[band(40.0)]), seconds=3)
    assert "stiff_spot" in raised and "vessel" not in raised, raised
    assert nearest_taxel(sim, (30.0, 15.0)) in raised["stiff_spot"][0].taxels


@pytest.mark.parametrize("contrast", [1.3, 1.6])
def test_a_disc_of_low_contrast_is_no_stiff_spot(contrast):
    raised, _ = alerts(phantom(20.0, inclusions=[disc(20.0 * contrast, 3.0)]), seconds=4)
    assert "stiff_spot" not in raised, raised


def test_a_disc_away_from_the_jaw_raises_nothing():
    raised, _ = alerts(phantom(6.0, inclusions=[disc(60.0)]), (50.0, 15.0), seconds=4)
    assert not raised.get("stiff_spot") and not raised.get("vessel"), raised


@pytest.mark.parametrize("hold", [True, False])  # a held grasp, and the simulator's repeating 2 s holds
@pytest.mark.parametrize("background_kpa, thickness_mm, prony", [(3.0, 5.0, ()), (10.0, 4.0, ()),
                                                                 (10.0, 4.0, PRONY)])
def test_a_pulsing_band_raises_vessel_within_three_beats_and_a_still_one_never(background_kpa, thickness_mm,
                                                                             prony, hold):
    pulsing = phantom(background_kpa, thickness_mm, [band(40.0, 20.0, 1.2)], prony)
    raised, sim = alerts(pulsing, seconds=6, hold=hold)
    assert "vessel" in raised, raised
    first = raised["vessel"][0]
    steady_s = 0.3 if hold else 0.5  # the jaw is closed from then on
    assert first.t_s - steady_s <= 3 / 1.2 + 0.1  # within three beats
    assert first.value == pytest.approx(72.0, abs=4.0)
    assert nearest_taxel(sim, (30.0, 15.0)) in first.taxels
    still = phantom(background_kpa, thickness_mm, [band(40.0)], prony)
    raised, _ = alerts(still, seconds=6, hold=hold)
    assert "vessel" not in raised, raised


@pytest.mark.parametrize("rate_hz", [0.8, 2.5])
def test_vessel_rates_from_slow_to_fast_in_a_held_grasp(rate_hz):
    raised, _ = alerts(phantom(3.0, 5.0, [band(40.0, 20.0, rate_hz)]), seconds=6)
    assert raised["vessel"][0].value == pytest.approx(60 * rate_hz, abs=4.0)
    assert raised["vessel"][0].t_s - 0.3 <= max(3 / rate_hz, 1.5) + 0.1  # three beats (1.5 s when fast)


def test_a_band_along_the_jaw_pulses_under_every_position_along_it():
    ph = phantom(3.0, 5.0, [band(40.0, 20.0, 1.2, width_mm=3.0, angle_deg=0.0)])
    for x in (10.0, 30.0, 50.0):
        raised, _ = alerts(ph, (x, 15.0), seconds=5)
        assert "vessel" in raised, x
