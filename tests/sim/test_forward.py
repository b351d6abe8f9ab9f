"""The forward model: taxel placement, load sharing, films, determinism."""

import numpy as np
import pytest

from devices.types import FrameGenerator
from sim.cell import solve_cell
from sim.films import FilmModel
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import parse_phantom
from sim.taxel_field import taxel_positions_mm

DISC = {
    "name": "disc", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 10.0,
    "inclusions": [{"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0, "modulus_kpa": 80.0}],
}
UNIFORM = {"name": "u", "thickness_mm": 3.0, "size_mm": [200.0, 200.0], "modulus_kpa": 30.0}


def quiet(phantom, **kw):
    films = FilmModel(100.0, 100.0, 1e9, (0.0, 0.0))  # no noise, no high-pass: counts track force
    kw.setdefault("film_mismatch", 0.0)
    kw.setdefault("encoder_sd_mm", 0.0)  # an exact jaw encoder
    return TissueSimulator(parse_phantom(phantom), films=films, **kw)


def test_taxel_placement_formula():
    sim = quiet(UNIFORM)
    info = sim.info
    x, y = taxel_positions_mm(info, 12.5, -4.0)
    assert x.shape == (info.rows, info.cols)
    for r, c in [(0, 0), (info.rows - 1, info.cols - 1), (3, 5)]:
        assert x[r, c] == pytest.approx(12.5 + (r - (info.rows - 1) / 2) * info.pitch_mm)
        assert y[r, c] == pytest.approx(-4.0 + (c - (info.cols - 1) / 2) * info.pitch_mm)


def test_is_a_frame_generator_with_int16_frames():
    sim = quiet(UNIFORM)
    assert isinstance(sim, FrameGenerator)
    frames = sim.generate(25)
    assert frames.dtype == np.int16 and frames.shape == (25, *sim.info.shape)


def test_uniform_tissue_loads_the_middle_evenly_its_edges_more_and_splits_by_the_cell():
    sim = quiet(UNIFORM, profile=GraspProfile.hold_and_vibrate(vibration_n=0.0), position_mm=(100.0, 100.0))
    counts = sim.generate(1000).astype(float)
    hold = counts[-1]
    total = hold[..., 1] * sim.info.volts_per_count[1] / 0.1  # newtons through each total film (0.1 V/N)
    middle = total[4:-4, 2:-2]
    assert np.ptp(middle) < 0.05 * middle.mean()  # away from the jaw's edges the load is shared evenly
    # the tissue beyond the jaw holds the squeezed tissue back from bulging: the rim carries more
    assert total[0, 0] > 1.2 * middle.mean() and total[0, 4] > 1.1 * middle.mean()
    assert total.sum() == pytest.approx(sim.profile.target_force_n, rel=0.01)
    volts = hold * np.asarray(sim.info.volts_per_count)
    ratio = volts[..., 0].sum() / volts[..., 1].sum()
    f = sim.face  # the films' ratio is the taxel cell's, whatever the load
    cell = float(solve_cell(30.0, 3.0, f.pitch_mm, f.area_ratio, f.compliant_stiffness_kpa_per_mm).force_ratio)
    assert ratio == pytest.approx(cell, rel=0.01)


def test_stiffer_taxels_carry_more_load_and_off_tissue_taxels_none():
    sim = quiet(DISC, profile=GraspProfile.hold_and_vibrate(vibration_n=0.0), position_mm=(30.0, 15.0))
    hold = sim.generate(1000)[-1].astype(float)
    truth = sim.taxel_modulus_kpa()
    r, c = np.unravel_index(np.argmax(hold[..., 1]), truth.shape)
    assert truth[r, c] == truth.max()
    edge = quiet(DISC, profile=GraspProfile.hold_and_vibrate(vibration_n=0.0), position_mm=(1.0, 15.0))
    off = ~edge.contact()
    assert off.any() and (~off).any()
    frame = edge.generate(1000)[-1]
    assert np.all(frame[off] == 0) and np.all(frame[~off][:, 1] > 0)


def test_highpass_decays_a_static_hold():
    films = FilmModel(500.0, 500.0, 0.2, (0.0, 0.0))
    sim = TissueSimulator(parse_phantom(UNIFORM), films=films,
                          profile=GraspProfile.hold_and_vibrate(vibration_n=0.0))
    counts = sim.generate(3000)
    assert abs(counts[-1, ..., 1]).max() <= 1  # 2.7 s after closing, the amplifier has forgotten it
    assert counts[300:400, ..., 1].max() > 50


def test_saturation_clips_to_int16():
    films = FilmModel(1e7, 1e7, 1e9, (0.0, 0.0))
    sim = TissueSimulator(parse_phantom(UNIFORM), films=films,
                          profile=GraspProfile.hold_and_vibrate())
    counts = sim.generate(500)
    assert counts.max() == 32767


def test_deterministic_for_a_seed_and_independent_of_chopping():
    a = TissueSimulator(parse_phantom(DISC), seed=7).generate(700)
    sim_b = TissueSimulator(parse_phantom(DISC), seed=7)
    b = np.concatenate([sim_b.generate(n) for n in (1, 6, 93, 300, 300)])
    assert np.array_equal(a, b)
    assert np.array_equal(sim_b.with_settings().generate(700), a)  # a fresh copy starts at frame 0
    c = sim_b.with_settings(seed=8).generate(700)
    assert not np.array_equal(a, c)
    noise = (a.astype(int) - c.astype(int))
    assert noise.std() > 0.5  # the seeds differ by noise of the order of the default 1 count rms


def test_grasp_profile_phases():
    p = GraspProfile(target_force_n=2.0, open_s=0.1, close_s=0.2, hold_s=1.0, release_s=0.2,
                     vibration_hz=10.0, vibration_n=0.1, repeat=False)
    t = np.array([0.05, 0.2, 0.3, 0.325, 0.35, 1.0, 1.6, 2.0])
    f = p.force_n(t)
    assert f[0] == 0.0
    assert f[1] == pytest.approx(1.0)
    assert f[2] == pytest.approx(2.0)
    assert f[3] == pytest.approx(2.1)  # a quarter of a 10 Hz period into the hold
    assert f[4] == pytest.approx(2.0, abs=1e-9)
    assert f[6] == 0.0 and f[7] == 0.0
    rep = GraspProfile(target_force_n=2.0, open_s=0.1, close_s=0.2, hold_s=1.0, release_s=0.2)
    assert rep.force_n(0.3 + rep.period_s) == pytest.approx(rep.force_n(0.3))
    hold = GraspProfile.hold_and_vibrate(target_force_n=2.0, vibration_n=0.2)
    assert hold.force_n(1000.0 + 0.3 + 0.025) == pytest.approx(2.2)


def test_set_position_moves_the_jaw_and_restart_grasp():
    sim = quiet(DISC, position_mm=(10.0, 15.0))
    assert np.nanmax(sim.taxel_modulus_kpa()) == 10.0
    sim.set_position(30.0, 15.0)
    assert sim.position_mm == (30.0, 15.0)
    assert sim.taxel_modulus_kpa().max() == 80.0


def test_pulsing_vessel_modulates_the_split():
    vessel = {"name": "v", "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 3.0,
              "inclusions": [{"shape": "vessel", "center_mm": [30.0, 15.0], "width_mm": 6.0,
                              "angle_deg": 90.0, "modulus_kpa": 40.0, "pulse_hz": 2.0, "pulse_kpa": 20.0}]}
    sim = quiet(vessel, position_mm=(30.0, 15.0))
    assert sim.taxel_modulus_kpa(0.125).max() == pytest.approx(60.0)
    assert sim.taxel_modulus_kpa(0.375).max() == pytest.approx(40.0)


def test_strain_stiffening_and_relaxation_from_the_phantom_file_raise_the_ratio():
    def hold_ratio(phantom, vibration_n=0.0):
        sim = quiet(phantom, profile=GraspProfile.hold_and_vibrate(vibration_n=vibration_n))
        counts = sim.generate(1200).astype(float) * np.asarray(sim.info.volts_per_count)
        if vibration_n == 0:
            return counts[-1, ..., 0].sum() / counts[-1, ..., 1].sum()
        x, y = counts[-500:, ..., 1].sum(axis=(1, 2)), counts[-500:, ..., 0].sum(axis=(1, 2))
        return np.polyfit(x, y, 1)[0]  # the slope the pipeline reads at 10 Hz

    linear = hold_ratio(UNIFORM)
    assert parse_phantom(UNIFORM).linear_elastic
    stiff = {**UNIFORM, "stiffening": "neo-hookean"}
    assert not parse_phantom(stiff).linear_elastic
    assert hold_ratio(stiff) > linear * 1.01  # squeezed rubber is stiffer
    relaxing = {**UNIFORM, "prony": [{"g": 1.0, "tau_s": 0.05}]}
    # at 10 Hz (omega tau = 3) the branch is mostly engaged: the films see E (1 + g) more than E
    assert hold_ratio(relaxing, vibration_n=0.5) > hold_ratio(UNIFORM, vibration_n=0.5) * 1.05


def test_static_and_general_paths_agree_and_are_the_pipelines_highpass_on_every_taxel():
    """Fixed loads per jaw newton and per-frame loads give the same volts: each film's HighPass."""
    from feedback.conditioning import HighPass

    films = FilmModel(1000.0, 1000.0, 0.05, (0.0, 0.0))
    sim = TissueSimulator(parse_phantom(DISC), films=films, position_mm=(28.0, 14.0))
    ref = TissueSimulator(parse_phantom(DISC), films=films, position_mm=(28.0, 14.0))
    ref._static = False  # the general path: loads evaluated frame by frame
    hp = HighPass(0.05, sim.info.sample_rate_hz, sim.info.shape)
    chunks = []
    for n, pos in ((300, None), (7, (31.0, 15.0)), (900, None)):
        if pos:
            sim.set_position(*pos)
            ref.set_position(*pos)
        fast = sim._volts_locked(n)
        forces = ref._volts_locked(n)  # volts of the general path
        chunks.append((fast, forces))
    fast = np.concatenate([c[0] for c in chunks])
    general = np.concatenate([c[1] for c in chunks])
    np.testing.assert_allclose(fast, general, rtol=1e-9, atol=1e-15)
    # and the general path is the pipeline's HighPass of the film forces, with each film's own
    # time constant and sensitivity (the simulated device's few-percent mismatch)
    sim2 = TissueSimulator(parse_phantom(DISC), films=films, position_mm=(28.0, 14.0))
    assert np.ptp(sim2.film_tau_s) > 0.001 and np.ptp(sim2.film_gain) > 0.01
    n = 500
    jaw = sim2.profile.force_n(np.arange(n) / sim2.info.sample_rate_hz)
    unit = sim2._loads.unit()
    own = HighPass(sim2.film_tau_s, sim2.info.sample_rate_hz, sim2.info.shape)
    volts_per_n = films.volts_per_newton((sim2.info.rows, sim2.info.cols)) * sim2.film_gain
    expected = own(jaw[:, None, None, None] * unit) * volts_per_n
    np.testing.assert_allclose(sim2._volts_locked(n), expected, rtol=1e-9, atol=1e-15)
    nominal = TissueSimulator(parse_phantom(DISC), films=films, position_mm=(28.0, 14.0), film_mismatch=0.0,
                              tau_mismatch=0.0)
    expected = hp(jaw[:, None, None, None] * unit) * films.volts_per_newton((sim2.info.rows, sim2.info.cols))
    np.testing.assert_allclose(nominal._volts_locked(n), expected, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("profile", [
    GraspProfile(),
    GraspProfile.hold_and_vibrate(),
    GraspProfile(hold_s=1.2345),  # a period of no whole number of frames: computed, not looked up
    GraspProfile(repeat=False),
])
def test_jaw_force_lookup_equals_the_profile(profile):
    sim = quiet(UNIFORM, profile=profile)
    k = np.arange(0, 20000, 7)
    np.testing.assert_allclose(sim._jaw_force_locked(k), profile.force_n(k / sim.info.sample_rate_hz),
                               rtol=0, atol=1e-9)


def test_set_position_from_another_thread_while_generating():
    import threading

    sim = quiet(DISC, position_mm=(10.0, 15.0))
    stop = threading.Event()
    errors = []

    def mover():
        try:
            for i in range(120):  # 12 positions, each solved once (sim.contact keeps them)
                sim.set_position(10.0 + (i % 12), 15.0)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)
        finally:
            stop.set()

    thread = threading.Thread(target=mover)
    thread.start()
    frames = 0
    while not stop.is_set():
        frames += len(sim.generate(13))
    thread.join()
    assert not errors and frames > 0
    assert sim.position_mm == (10.0 + 119 % 12, 15.0)
    assert sim.time_s == pytest.approx(frames / sim.info.sample_rate_hz)


def test_the_jaw_gap_lifts_off_touches_and_squeezes_as_a_neo_hookean_layer():
    from sim.tissue_loads import neo_hookean_stretch

    profile = GraspProfile(target_force_n=6.0, vibration_n=0.0, open_s=0.2, close_s=0.3, hold_s=1.0)
    sim = quiet(UNIFORM, profile=profile, position_mm=(100.0, 100.0))
    sim.generate(1800)
    gap = sim.last_jaw_gaps_mm()
    t = np.arange(1800) / sim.info.sample_rate_hz
    force = profile.force_n(t)
    lifted = force == 0
    # off the tissue: thickness plus the stroke times the opening, at the tissue's surface when it touches
    np.testing.assert_allclose(gap[lifted], 3.0 + profile.open_stroke_mm * profile.opening(t[lifted]))
    assert gap[100] == pytest.approx(3.0 + profile.open_stroke_mm)  # fully open half-way through
    assert gap[199] == pytest.approx(3.0, abs=2e-3) and gap[200] == pytest.approx(3.0)
    # squeezing: lambda T, (E/3)(lambda^-2 - lambda) the mean pressure over the 16 x 8 mm face
    held = gap[900]
    stress_over_e = 6.0 / 128.0 * 1e3 / 30.0
    lam = held / 3.0
    assert (lam**-2 - lam) / 3.0 == pytest.approx(stress_over_e, rel=1e-6)
    assert lam == pytest.approx(float(neo_hookean_stretch(stress_over_e)))
    assert 0.2 <= lam < 1.0 and np.all(np.diff(gap[200:500]) <= 1e-12)  # closing only squeezes
    # a small force squeezes by the linear law F/(E A) T
    assert sim.jaw_gaps_mm(np.array([0.01]))[0] == pytest.approx(3.0 * (1 - 0.01 / (30e3 * 128e-6)), rel=1e-3)


def test_the_jaw_encoder_reports_the_gap_with_an_offset_of_its_own_within_the_device_files_uncertainty():
    profile = GraspProfile(target_force_n=6.0, vibration_n=0.0)
    exact = quiet(UNIFORM, profile=profile, position_mm=(100.0, 100.0))
    exact.generate(2000)
    truth = exact.last_jaw_gaps_mm()
    offsets = []
    for serial in (13, 14, 15, 16):
        sim = TissueSimulator.for_device(parse_phantom(UNIFORM), profile=profile, position_mm=(100.0, 100.0),
                                         device_serial=serial)
        sim.generate(2000)
        offsets.append(sim.last_jaw_gaps_mm() - truth)
    sd = 0.05  # the shipped device file's [jaw] gap_sd_mm
    for off in offsets:
        assert np.ptp(off) < 1e-9 and 0 < abs(off[0]) <= 3 * sd  # one fixed offset per instance
    assert len({round(float(o[0]), 9) for o in offsets}) == 4  # each instance its own


def test_the_jaw_gap_never_squeezes_soft_tissue_through():
    soft = dict(UNIFORM, modulus_kpa=2.0)
    sim = quiet(soft, profile=GraspProfile.hold_and_vibrate(target_force_n=12.0, vibration_n=0.0),
                position_mm=(100.0, 100.0))
    sim.generate(600)
    assert sim.last_jaw_gaps_mm()[-1] == pytest.approx(0.2 * 3.0)  # the stretch is not followed below 0.2


@pytest.mark.parametrize("profile", [
    GraspProfile(open_s=0.2, close_s=0.3, hold_s=1.0),  # a repeating grasp: lifts off every period
    GraspProfile.hold_and_vibrate(),  # a lead-in, then the vibration's period for ever
    GraspProfile(hold_s=1.2345),  # a period of no whole number of frames: no table
    GraspProfile(repeat=False),
])
def test_the_tabled_jaw_gap_equals_the_gap_solved_at_each_frame(profile):
    # the gap is looked up beside the force table (the Newton solve costs ~0.3 ms a call);
    # an index off by the lead-in or by a period would lift the jaw in the wrong frames
    sim = quiet(UNIFORM, profile=profile, position_mm=(100.0, 100.0))
    loads, rate = sim._loads, sim.info.sample_rate_hz
    done = 0
    for n in (1, 2, 7, 333, 1000, 2, 4096, 5):
        sim.generate(n)
        t = (done + np.arange(n)) / rate
        expected = loads.jaw_gap_mm(profile.force_n(t), profile.opening(t), profile.open_stroke_mm)
        np.testing.assert_allclose(sim.last_jaw_gaps_mm(), expected, rtol=0, atol=1e-9)
        done += n
    assert done / rate > 2 * (profile.period_s if profile.repeat and not profile.continuous else 0.1)
