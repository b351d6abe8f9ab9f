"""Equilibration: each film's gain and time constant, measured on one device and applied only to it."""

import dataclasses

import numpy as np
import pytest

from devices.log import LogWriter
from devices.types import DeviceInfo, FrameBlock
from feedback.calibration import load_calibration
from feedback.equilibration import film_time_constants
from feedback.pipeline import Pipeline
from sim.analysis import measure_equilibration
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import parse_phantom

SHEET = {"name": "sheet", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 30.0}
# a uniform load: a sheet cut to the face (tissue beyond the jaw would load the rim taxels more)
FACE_SHEET = {**SHEET, "size_mm": [16.0, 8.0]}


def blocks_of(sim, n):
    counts = sim.generate(n)
    f = np.arange(n)
    return FrameBlock(sim.info, counts, f.astype(np.uint32), (f * 1000).astype(np.uint64), f * 1e-3,
                      sim.last_jaw_gaps_mm())


def readings(block, curve, info=None):
    p = Pipeline(curve=curve)
    if info is not None:
        block = FrameBlock(info, block.counts, block.seq, block.device_time_us, block.host_time_s,
                           block.jaw_gap_mm)
    maps = p.process(block)
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.stack([m.modulus_kpa for m in maps[-40:]]), axis=0)
    return med, p


def test_film_time_constants_from_a_decay():
    t = np.arange(8) * 0.5
    tau = np.array([[1.8, 2.0], [2.2, 2.5]])
    means = 300.0 * np.exp(-t[:, None, None] / tau) * (1 + 1e-4 * np.random.default_rng(1).standard_normal((8, 2, 2)))
    got, sd = film_time_constants(means, t)
    np.testing.assert_allclose(got, tau, rtol=1e-3)
    assert 0 < sd < 1e-3
    with pytest.raises(ValueError, match="does not decay"):
        film_time_constants(np.exp(t)[:, None], t)
    with pytest.raises(ValueError, match="at least 4"):
        film_time_constants(means[:3], t[:3])


def test_a_devices_own_equilibration_corrects_its_films_and_no_other_devices():
    sim = TissueSimulator(parse_phantom(SHEET), profile=GraspProfile.hold_and_vibrate())
    assert sim.info.device_id.endswith("-sn13") and np.std(sim.film_gain) > 0.02  # films a few % apart
    block = blocks_of(sim, 3000)
    curve = load_calibration()  # the shipped calibration carries this simulated device's equilibration
    assert curve.equilibration.device_id == sim.info.device_id
    own, p = readings(block, curve)
    assert p.equilibration_note.startswith("equilibrated for")
    assert np.nanmedian(own) == pytest.approx(30.0, rel=0.03) and np.ptp(own) / 30.0 < 0.1
    # the same frames from another instance of the model: its films are its own, not corrected
    other = dataclasses.replace(sim.info, device_id="palpate-16x8-default-sn14")
    raw, p2 = readings(block, curve, other)
    assert "not on palpate-16x8-default-sn14" in p2.equilibration_note
    assert np.ptp(raw) / 30.0 > 0.3  # a 3 % film mismatch spreads soft readings by tens of percent
    # ideal counts without a device description are the device file's: never equilibrated
    ideal = Pipeline(curve=curve)
    ideal.process(block.counts)
    assert ideal.device is ideal.file_device


def test_equilibration_measured_from_a_uniform_recording(tmp_path):
    sim = TissueSimulator(parse_phantom(FACE_SHEET), profile=GraspProfile.hold_and_vibrate(), seed=4,
                          position_mm=(8.0, 4.0))
    log = tmp_path / "uniform.mcap"
    with LogWriter(log, sim.info, source="test uniform") as w:
        for _ in range(60):
            w.write_block(blocks_of(sim, 100))  # 6 s: one close and a long hold
    eq = measure_equilibration(log)
    assert eq.device_id == sim.info.device_id
    g = sim.film_gain
    for got, true in ((eq.rigid_gain, g[..., 0]), (eq.total_gain, g[..., 1])):
        rel = got / true
        assert np.std(rel / np.median(rel)) < max(3 * eq.gain_sd, 0.005)
    tau = sim.film_tau_s
    for got, true in ((eq.rigid_tau_s, tau[..., 0]), (eq.total_tau_s, tau[..., 1])):
        assert np.abs(got / true - 1).max() < max(5 * eq.tau_sd, 0.01)
    assert eq.applies_to(sim.info)
    assert not eq.applies_to(DeviceInfo(16, 8, 1000.0, sim.info.volts_per_count, 1.0, "another-array"))
