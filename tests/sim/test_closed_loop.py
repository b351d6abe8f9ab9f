"""The loop closes: simulated frames through the real feedback pipeline recover the phantom."""

import numpy as np
import pytest

from devices.types import FrameBlock
from feedback.pipeline import Pipeline
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom, parse_phantom

BACKGROUND_KPA, DISC_KPA = 10.0, 80.0
DISC_CENTRE = (30.0, 15.0)
HARD_DISC = {
    "name": "hard-disc", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": BACKGROUND_KPA,
    "inclusions": [{"shape": "disc", "center_mm": list(DISC_CENTRE), "radius_mm": 1.5,
                    "modulus_kpa": DISC_KPA}],
}


def run_pipeline(sim: TissueSimulator, seconds: float):
    n = int(seconds * sim.info.sample_rate_hz)
    counts = sim.generate(n)
    frames = np.arange(n)
    t_us = np.round(frames * 1e6 / sim.info.sample_rate_hz).astype(np.uint64)
    pipeline = Pipeline()
    maps = []
    for start in range(0, n, 250):  # as a GUI would feed it, in blocks
        stop = min(start + 250, n)
        block = FrameBlock(sim.info, counts[start:stop], frames[start:stop].astype(np.uint32),
                           t_us[start:stop], t_us[start:stop] * 1e-6)
        maps.extend(pipeline.process(block))
    return maps


def held(maps, after_s):
    return [m for m in maps if m.t_s >= after_s]


@pytest.mark.parametrize("position", [(31.0, 14.5), (26.7, 17.2), (30.0, 15.0)])
def test_hard_disc_is_found_and_moduli_recovered(position):
    sim = TissueSimulator(parse_phantom(HARD_DISC), profile=GraspProfile.hold_and_vibrate(),
                          position_mm=position, seed=11)  # default noise
    maps = held(run_pipeline(sim, 2.5), after_s=1.0)
    assert maps
    modulus = np.nanmedian(np.stack([m.modulus_kpa for m in maps]), axis=0)
    contact = np.all(np.stack([m.contact for m in maps]), axis=0)
    assert contact.sum() > 100
    estimate = np.where(contact, modulus, -np.inf)
    r, c = np.unravel_index(np.argmax(estimate), estimate.shape)
    from sim.taxel_field import taxel_positions_mm

    x, y = taxel_positions_mm(sim.info, *position)
    distance = np.hypot(x[r, c] - DISC_CENTRE[0], y[r, c] - DISC_CENTRE[1])
    assert distance <= sim.info.pitch_mm, (r, c, distance)
    truth = sim.taxel_modulus_kpa()
    background = contact & (truth == BACKGROUND_KPA)
    disc = contact & (truth >= 0.9 * DISC_KPA)  # taxels (almost) wholly on the disc
    assert disc.any()
    bg_est = np.nanmedian(modulus[background])
    disc_est = np.nanmedian(modulus[disc])
    assert bg_est == pytest.approx(BACKGROUND_KPA, rel=0.25)
    assert disc_est / bg_est >= 0.5 * DISC_KPA / BACKGROUND_KPA


def test_grasp_cycles_close_the_loop_too():
    """The repeating grasp (close, squeeze, vibrating hold, release) reads during each hold."""
    sim = TissueSimulator(parse_phantom(HARD_DISC), position_mm=(30.0, 15.0), seed=5)
    maps = run_pipeline(sim, 2.8)
    hold = [m for m in maps if 1.2 <= m.t_s <= 2.5]
    modulus = np.nanmedian(np.stack([m.modulus_kpa for m in hold]), axis=0)
    truth = sim.taxel_modulus_kpa()
    assert np.nanmedian(modulus[truth == BACKGROUND_KPA]) == pytest.approx(BACKGROUND_KPA, rel=0.25)
    released = [m for m in maps if m.t_s > 2.8 - 0.05]
    assert not released or not released[-1].contact.any()


def test_rubber_samples_come_out_in_table_3_order():
    """Simulated and analysed, the six rubber samples rank as the paper's Table 3 ratios do."""
    table3_ratio = {1: 0.329, 2: 0.139, 3: 0.178, 4: 0.223, 5: 0.168, 6: 0.283}
    measured = {}
    for sample in table3_ratio:
        sim = TissueSimulator(load_phantom(f"rubber-sample-{sample}"),
                              profile=GraspProfile.hold_and_vibrate(), seed=100 + sample)
        maps = held(run_pipeline(sim, 1.6), after_s=1.0)
        measured[sample] = float(np.nanmedian(np.stack([m.force_ratio for m in maps])))
        modulus = float(np.nanmedian(np.stack([m.modulus_kpa for m in maps])))
        assert modulus == pytest.approx(sim.phantom.modulus_kpa, rel=0.1)
    expected_order = sorted(table3_ratio, key=table3_ratio.get, reverse=True)
    assert expected_order == [1, 6, 4, 3, 5, 2]
    assert sorted(measured, key=measured.get, reverse=True) == expected_order


def test_training_mode_moving_the_grasp_moves_the_hard_spot():
    """SimulatedSource (as fast as possible) into the pipeline; the grasp moves onto the disc."""
    from sim.source import SimulatedSource

    sim = TissueSimulator(parse_phantom(HARD_DISC), profile=GraspProfile.hold_and_vibrate(),
                          position_mm=(12.0, 15.0), seed=3)
    rate = sim.info.sample_rate_hz
    # a short queue: as fast as possible, the worker runs ahead of the reader by at most that
    source = SimulatedSource(sim, realtime=False, block_frames=50, max_frames=int(4.0 * rate),
                             queue_blocks=2)
    pipeline = Pipeline()
    before, after = [], []
    moved = False
    source.start()
    try:
        while not source.finished:
            block = source.read(timeout=0.5)
            if block is None:
                continue
            for m in pipeline.process(block):
                (after if moved else before).append(m)
            if not moved and block.device_time_us[-1] >= 2.0e6:
                source.set_position(30.0, 15.0)  # the disc comes under the jaw's middle
                moved = True
    finally:
        source.stop()
    assert moved and source.stats.frames == int(4.0 * rate)

    def peak(maps):
        modulus = np.nanmedian(np.stack([m.modulus_kpa for m in maps]), axis=0)
        return float(np.nanmax(modulus)), np.unravel_index(np.nanargmax(modulus), modulus.shape)

    top_before, _ = peak([m for m in before if m.t_s > 1.0])
    top_after, (r, c) = peak([m for m in after if m.t_s > 3.0])
    assert top_before == pytest.approx(BACKGROUND_KPA, rel=0.25)  # the disc is outside the jaw
    assert top_after > 4 * BACKGROUND_KPA
    assert abs(r - (sim.info.rows - 1) / 2) <= 1 and abs(c - (sim.info.cols - 1) / 2) <= 1
