"""The pipeline end to end on signals synthesised forward from known moduli."""

import dataclasses

import numpy as np
import pytest

from devices.emulator import SyntheticGenerator, default_info
from devices.errors import InvalidValueError
from devices.types import DeviceInfo, FrameBlock, SourceState
from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.device_config import load_device_config
from feedback.health import HealthSettings
from feedback.pipeline import Pipeline, PipelineSettings
from feedback.types import NO_CLASS, Flag
from tests.feedback.synth import (
    ModelCurve,
    ThresholdClasses,
    as_block,
    film_counts,
    noise_sweep,
    squeeze_force_n,
    vibration_force_n,
)

DEV = load_device_config()
CURVE = load_calibration()
CLASSES = load_classes()
RATE = DEV.sample_rate_hz


# moduli_map() gives taxels moduli apart from their neighbours' under equal total forces: no tissue does
# that (a stiffer spot carries more of the load), and the health check reads it, rightly, as rigid films
# whose gain moved (tests/feedback/test_health.py). These tests are of the readings, so it is off here.
NO_GAIN_CHECK = PipelineSettings(health=HealthSettings(gain_check=False))


def run(counts, block=None, pipeline=None, settings=None):
    if settings is not None and settings.health.gain_check:
        settings = dataclasses.replace(settings, health=NO_GAIN_CHECK.health)
    p = pipeline or Pipeline(DEV, CURVE, CLASSES, settings or NO_GAIN_CHECK)
    b = as_block(DEV, counts)
    if block is None:
        return p, p.process(b)
    maps = []
    for a in range(0, len(b), block):
        maps += p.process(b.slice(a, a + block))
    return p, maps


def moduli_map():
    """A soft background with a stiff inclusion and a graded column: 8..400 kPa."""
    e = np.full((DEV.rows, DEV.cols), 20.0)
    e[:, 0] = np.geomspace(8.0, 400.0, DEV.rows)
    e[5:9, 3:6] = 250.0
    return e


@pytest.mark.parametrize("signal", ["vibration", "squeeze"])
def test_recovers_modulus_within_5_percent_at_zero_noise(signal):
    n = int(3 * RATE)
    total = (vibration_force_n(n, RATE, 0.2, 0.05) if signal == "vibration"
             else squeeze_force_n(n, RATE, 0.3))
    e = moduli_map()
    p, maps = run(film_counts(DEV, CURVE.force_ratio(e), total))
    assert len(maps) == n // p.hop_frames
    reading = [m for m in maps[-20:] if (m.flag == Flag.OK).all()]
    assert len(reading) >= 10  # the squeeze has a few no-contact hops at its troughs
    for m in reading:
        err = np.abs(m.modulus_kpa / e - 1)
        assert err.max() < 0.05, err.max()
        assert (m.modulus_lo_kpa <= m.modulus_kpa).all() and (m.modulus_kpa <= m.modulus_hi_kpa).all()
        assert np.array_equal(m.class_index, CLASSES.classify(e, m.flag))
        assert ((0 <= m.tooth_protrusion) & (m.tooth_protrusion <= 1)).all()
    # tooth protrusion falls as the tissue stiffens (Section 6)
    col = reading[-1].tooth_protrusion[:, 0]
    assert np.all(np.diff(col) < 0)


def test_error_grows_with_noise_and_stays_small_without():
    rows = noise_sweep(noise_counts=(0.0, 3.0, 10.0, 30.0, 100.0), moduli_kpa=(30.0,), seconds=2.0)
    med = [r[2] for r in rows]
    assert med[0] < 0.5
    assert med[0] < med[1] < med[2] < med[3] < 10.0
    share = [r[4] for r in rows]
    assert share[:4] == [1.0, 1.0, 1.0, 1.0]
    assert share[4] < 0.5  # at 100 counts the gate refuses most readings rather than guess


def test_quasi_static_force_follows_the_grasp():
    n = int(4 * RATE)
    total = squeeze_force_n(n, RATE, 0.3, period_s=2.0)
    p, maps = run(film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 40.0)), total))
    hop = p.hop_frames
    for m in maps:
        i = int(round(m.t_s * RATE))
        true_hop = total[i - hop + 1:i + 1].mean()
        assert abs(m.total_force_n[3, 3] - true_hop) < 0.001 + 0.01 * true_hop
        # the leak (120 s) costs up to t/leak_s of a held force
        assert abs(m.grasp_force_n - 128 * true_hop) < 0.1 + 0.01 * 128 * true_hop


def test_gate_no_contact_pure_noise_and_static_load():
    n = int(12 * RATE)
    e = np.full((16, 8), 50.0)
    ratio = CURVE.force_ratio(e)
    # no contact, only noise
    _, maps = run(film_counts(DEV, ratio, np.zeros(n), noise_counts=20.0, seed=1))
    assert all((m.flag == Flag.NO_READING).all() and not m.contact.any() for m in maps)
    assert all((m.class_index == NO_CLASS).all() for m in maps)
    # a static load: pressed in, then held; once the amplifier has forgotten it no window passes the
    # gate, and each taxel keeps the reading of the press, marked held with its age
    hold = vibration_force_n(n, RATE, 0.3, 0.0, ramp_s=0.5)
    _, maps = run(film_counts(DEV, ratio, hold))
    last = maps[-1]
    assert last.contact.all() and (last.amplitude_n < 0.003).all()
    assert last.held.all() and (last.flag == Flag.OK).all() and (last.held_age_s > 5.0).all()
    assert np.allclose(last.modulus_kpa, 50.0, rtol=0.05)
    fresh = [m for m in maps if m.held is not None and not m.held.any() and (m.flag == Flag.OK).all()]
    assert fresh and fresh[-1].t_s < 5.0  # from the press and the amplifier's decay after it, none since
    # pure noise on a held load: enough amplitude, no correlation -> no new reading (the press's is held)
    _, maps = run(film_counts(DEV, ratio, hold, noise_counts=25.0, seed=2))
    last = maps[-1]
    assert last.contact.all() and (last.amplitude_n >= 0.003).all()
    assert (last.quality_r2 < 0.8).all() and last.held.all() and (last.held_age_s > 5.0).all()


def _stream():
    """Vibration, a release, noise, a saturated taxel and an idle stretch long enough to auto-tare."""
    n = int(10 * RATE)
    total = vibration_force_n(n, RATE, 0.2, 0.05)
    total[3000:] = np.linspace(total[3000], 0.0, 200).tolist() + [0.0] * (n - 3200)
    counts = film_counts(DEV, CURVE.force_ratio(moduli_map()), total, noise_counts=2.0, seed=5,
                         offset_counts=12.0).copy()
    counts[1200:1260, 2, 2, 1] = 32767
    return counts


def _fields(m):
    return [m.rigid_force_n, m.total_force_n, m.force_ratio, m.force_ratio_se, m.modulus_kpa,
            m.modulus_lo_kpa, m.modulus_hi_kpa, m.quality_r2, m.amplitude_n, m.tooth_protrusion]


@pytest.mark.parametrize("hop_s", [0.025, 0.05])
def test_answers_do_not_depend_on_chopping(hop_s):
    counts = _stream()
    settings = PipelineSettings(hop_s=hop_s)
    p, ref = run(counts, block=1000, settings=settings)
    assert p.hop_frames == round(hop_s * RATE) and len(ref) == len(counts) // p.hop_frames
    for block in (1, 7):
        _, maps = run(counts, block=block, settings=settings)
        assert_same_maps(maps, ref)


def assert_same_maps(maps, ref) -> None:
    """Every field of every map alike (floats to 1e-12), discrete fields, alerts and cues equal."""
    assert len(maps) == len(ref) > 0
    for a, b in zip(maps, ref, strict=True):
        assert a.t_s == b.t_s and a.device_time_s == b.device_time_s and a.grasp_force_n == pytest.approx(b.grasp_force_n, rel=1e-12)
        for x, y in zip(_fields(a), _fields(b), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15, equal_nan=True)
        for x, y in ((a.flag, b.flag), (a.class_index, b.class_index), (a.contact, b.contact),
                     (a.invalid, b.invalid)):
            assert np.array_equal(x, y)
        assert a.alerts == b.alerts and a.cues == b.cues and a.edges == b.edges and a.tone == b.tone


@pytest.mark.parametrize("cut", ["single frames", "7 frames", "random"])
def test_shipped_pipeline_on_the_emulators_stream_does_not_depend_on_chopping(cut):
    """The shipped device, calibration and classes on another input: the emulator's synthetic tissue."""
    info = default_info()
    n = 1500
    counts = SyntheticGenerator(info, seed=2).generate(n)
    seq = np.arange(n, dtype=np.uint32)
    block = FrameBlock(info, counts, seq, seq.astype(np.uint64) * 1000, seq / 1000.0)
    cuts = {"single frames": list(range(n + 1)), "7 frames": [*range(0, n, 7), n],
            "random": sorted({0, n, *np.random.default_rng(5).integers(1, n, 80).tolist()})}[cut]

    def maps(cuts):
        p = Pipeline()
        return [m for a, b in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(block.slice(a, b))]

    ref = maps([0, n])
    assert any((np.asarray(m.flag) == Flag.OK).any() for m in ref), "the stream must give readings"
    assert_same_maps(maps(cuts), ref)


def test_saturated_taxel_is_flagged_not_guessed_and_auto_tare_clears_it():
    p, maps = run(_stream())
    at = [m for m in maps if 1.3 < m.t_s < 2.5]
    for m in at:
        assert m.invalid[2, 2] and m.flag[2, 2] == Flag.NO_READING and np.isnan(m.total_force_n[2, 2])
        assert (m.flag[0:2, 4:8] == Flag.OK).all()  # the rest keeps reading
    # idle from 3.2 s: once the release tail is below 2 mN RMS (about 4 s) and
    # 2 s more have passed quietly, the pipeline tares itself and the fault clears
    assert not maps[-1].invalid.any()
    assert np.abs(maps[-1].total_force_n).max() < 0.005  # residual ADC offset drift, 12 counts


def test_offsets_are_learnt_once_the_amplifier_has_settled():
    n = int(16 * RATE)
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 30.0)), np.zeros(n),
                         noise_counts=1.0, offset_counts=40.0)
    _, maps = run(counts)
    early = [m for m in maps if m.t_s < 2.0]
    assert np.abs(early[-1].total_force_n).max() > 0.004  # 40 counts integrate to a drift
    late = [m for m in maps if m.t_s > 12.0]
    assert all(np.abs(m.total_force_n).max() < 0.001 for m in late)
    assert not any(m.contact.any() for m in maps)


def test_nan_samples_flag_their_taxel(tmp_path):
    n = int(2 * RATE)
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 30.0)),
                         vibration_force_n(n, RATE, 0.2, 0.05)).astype(np.float64)
    counts[700:705, 4, 1, 0] = np.nan
    p = Pipeline(DEV, CURVE, CLASSES)
    maps = p.process(counts)
    last = maps[-1]
    assert last.invalid[4, 1] and last.flag[4, 1] == Flag.NO_READING
    assert np.isnan(last.modulus_kpa[4, 1]) and np.isnan(last.total_force_n[4, 1])
    assert last.flag[4, 2] == Flag.OK and np.isfinite(last.grasp_force_n)


def test_shape_or_device_mismatch_is_one_clear_error():
    p = Pipeline(DEV, CURVE, CLASSES)
    with pytest.raises(InvalidValueError, match=r"shape \(10, 16, 4, 2\)"):
        p.process(np.zeros((10, 16, 4, 2), dtype=np.int16))
    other = DeviceInfo(8, 8, 1000.0, (1e-6, 1e-5), 1.0, "other")
    blk = FrameBlock(other, np.zeros((3, 8, 8, 2), np.int16), np.arange(3), np.arange(3), np.zeros(3))
    with pytest.raises(InvalidValueError, match="8x8 do not match device file"):
        p.process(blk)
    with pytest.raises(InvalidValueError, match="min_r2"):
        PipelineSettings(min_r2=1.5)


def test_reset_to_a_new_device_shape(tmp_path):
    text = (DEV.source and open(DEV.source).read()).replace("rows = 16", "rows = 4")
    (tmp_path / "small.toml").write_text(text)
    small = load_device_config(tmp_path / "small.toml")
    p = Pipeline(DEV, CURVE, CLASSES)
    p.reset(small)
    maps = p.process(np.zeros((100, 4, 8, 2), dtype=np.int16))
    assert len(maps) == 100 // p.hop_frames and maps[0].modulus_kpa.shape == (4, 8)


def test_manual_tare_zeroes_a_held_force():
    n = int(2 * RATE)
    hold = vibration_force_n(n, RATE, 0.1, 0.0, ramp_s=0.2)
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 30.0)), hold)
    p, maps = run(counts[:1000])
    assert maps[-1].total_force_n[0, 0] == pytest.approx(0.1, abs=0.002)
    p.tare()
    maps = p.process(as_block(DEV, counts[1000:], 1000))
    assert abs(maps[-1].total_force_n[0, 0]) < 0.002


def test_sensor_lost_map_says_no_data_then_recovers():
    n = int(2 * RATE)
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 30.0)), vibration_force_n(n, RATE, 0.05, 0.02))
    p, maps = run(counts[:1000])
    assert maps[-1].live and (maps[-1].flag == Flag.OK).all()
    lost = p.set_source_state(SourceState.STALLED, 1.0)
    assert p.latest is lost and not lost.live and lost.source_state is SourceState.STALLED
    assert np.isnan(lost.modulus_kpa).all() and np.isnan(lost.total_force_n).all()
    assert [a.kind for a in lost.alerts] == ["sensor_lost"]
    assert [c.sound for c in lost.cues] == ["sensor_lost"]
    again = p.set_source_state(SourceState.DISCONNECTED, 4.5)
    assert [c.sound for c in again.cues] == ["sensor_lost"]  # repeats while lost
    p.set_source_state(SourceState.STREAMING, 5.0)
    maps = p.process(as_block(DEV, counts[1000:], 5000))
    assert maps[0].live and not maps[0].alerts
    assert [e.kind for e in maps[0].edges] == ["sensor_lost"] and not maps[0].edges[0].active
    assert "sensor_back" in [c.sound for m in maps for c in m.cues]
    # the window restarts after the gap: no reading until it has filled again
    assert (maps[0].flag == Flag.NO_READING).all() and (maps[-1].flag == Flag.OK).all()


def test_random_block_sizes_give_the_same_maps():
    counts = _stream()[:3000]
    _, ref = run(counts)
    rng = np.random.default_rng(11)
    p = Pipeline(DEV, CURVE, CLASSES, NO_GAIN_CHECK)
    b = as_block(DEV, counts)
    maps, a = [], 0
    while a < len(b):
        step = int(rng.integers(0, 180))  # zero-length blocks too
        maps += p.process(b.slice(a, a + step))
        a += step
    assert len(maps) == len(ref)
    for x, y in zip(maps, ref, strict=True):
        for u, v in zip(_fields(x), _fields(y), strict=True):
            np.testing.assert_array_equal(u, v)  # bit-identical
        assert x.alerts == y.alerts and x.cues == y.cues and np.array_equal(x.flag, y.flag)


@pytest.mark.parametrize("hop_s", [0.025, 0.05])
def test_hop_force_is_the_per_sample_inverse_of_the_amplifier(hop_s):
    """The closed form per hop equals InverseHighPass frame by frame, averaged over each hop."""
    from feedback.conditioning import InverseHighPass

    n = int(3 * RATE)
    rng = np.random.default_rng(4)
    total = 0.3 + 0.05 * np.cumsum(rng.normal(size=n)) / np.sqrt(n)  # wandering, always in contact
    # pressed from 0.06 N (above contact_on_n, so in contact from the first hop of any length) up
    total[:300] *= np.linspace(0.2, 1, 300)
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 40.0)), total)
    p, maps = run(counts, settings=PipelineSettings(hop_s=hop_s))
    assert all(m.contact.all() for m in maps)
    hop = p.hop_frames
    npc = DEV.newtons_per_count
    per_frame = InverseHighPass(DEV.tau_s, RATE, (16, 8, 2))(counts * npc)
    hop_mean = per_frame.reshape(-1, hop, 16, 8, 2).mean(axis=1)
    got = np.stack([np.stack([m.rigid_force_n, m.total_force_n], -1) for m in maps])
    np.testing.assert_allclose(got, hop_mean, atol=1e-9)  # always in contact: no leak


def test_shipped_defaults_construct_and_run():
    p = Pipeline()
    assert p.hop_frames == round(p.settings.hop_s * p.device.sample_rate_hz)
    maps = p.process(np.zeros((100, 16, 8, 2), dtype=np.int16))
    assert len(maps) == 100 // p.hop_frames and not maps[-1].contact.any() and maps[-1].live
    assert (maps[-1].class_index == NO_CLASS).all()


def test_stiff_spot_found_in_the_map_with_its_cue():
    n = int(2 * RATE)
    e = np.full((16, 8), 15.0)
    e[6:9, 2:4] = 60.0  # 4x its surroundings, but below the hardest class
    counts = film_counts(DEV, CURVE.force_ratio(e), vibration_force_n(n, RATE, 0.05, 0.02))
    _, maps = run(counts)
    raised = [m for m in maps if any(x.kind == "stiff_spot" and x.active for x in m.edges)]
    assert len(raised) == 1
    alert = next(a for a in raised[0].alerts if a.kind == "stiff_spot")
    assert set(alert.taxels) == {(r, c) for r in range(6, 9) for c in range(2, 4)}
    assert alert.value == pytest.approx(4.0, rel=0.05)  # 60 kPa over the surrounding 15 kPa
    # it says which question it answers: a stiff surface, by the ratio (these forces are uniform: 1.00x)
    assert alert.message == ("stiff spot: 4.0x the surrounding 15 kPa, 6 taxels at rows 6-8, cols 2-3; "
                             "a stiff surface (the force ratio), pressure 1.00x uniform tissue's")
    assert "stiff_spot" in [c.sound for c in raised[0].cues]
    assert all(a.kind != "overforce" for m in maps for a in m.alerts)
    # the tone follows the stiffest contacted taxel
    tone = maps[-1].tone
    assert tone.gain > 0 and tone.pitch_hz == pytest.approx(Pipeline(DEV, CURVE, CLASSES).settings.cues.pitch_hz(60.0), rel=0.01)


def test_sensor_lost_before_any_data_and_bad_state():
    p = Pipeline(DEV, CURVE, CLASSES)
    m = p.set_source_state(SourceState.DISCONNECTED, 12.0, "port vanished")
    assert not m.live and "port vanished" in m.alerts[0].message and m.tone.gain == 0
    with pytest.raises(InvalidValueError, match="SourceState"):
        p.set_source_state("stalled", 1.0)


def test_curve_and_classes_are_injectable():
    """Any curve and classes that keep the contract will do (here the rigid-indenter model)."""
    curve, classes = ModelCurve(), ThresholdClasses()
    e = np.full((16, 8), 30.0)
    e[2, 2] = 300.0
    counts = film_counts(DEV, curve.force_ratio(e), vibration_force_n(int(1.5 * RATE), RATE, 0.2, 0.05))
    maps = Pipeline(DEV, curve, classes).process(counts)
    last = maps[-1]
    np.testing.assert_allclose(last.modulus_kpa, e, rtol=0.01)
    assert last.class_index[2, 2] == classes.hardest and last.class_index[0, 0] == 1
    with pytest.raises(InvalidValueError, match="window_s"):
        Pipeline(DEV, curve, classes, PipelineSettings(window_s=0.005, hop_s=0.001))


def test_one_clock_from_the_first_frame_with_the_device_clock_kept():
    p = Pipeline(DEV, CURVE, CLASSES)
    n = 100
    t_us = (np.arange(n) * 1000 + 7_000_000).astype(np.uint64)  # device clock starts at 7 s
    host = 500.0 + np.arange(n) * 1e-3  # time.monotonic() on the host
    blk = FrameBlock(DEV.info, np.zeros((n, 16, 8, 2), np.int16), np.arange(n), t_us, host)
    maps = p.process(blk)
    assert maps[-1].t_s == pytest.approx(0.099) and maps[-1].device_time_s == pytest.approx(7.099)
    assert p.t_s_at(host[-1] + 2.5) == pytest.approx(0.099 + 2.5)
    lost = p.set_source_state(SourceState.STALLED, p.t_s_at(host[-1] + 2.5))
    assert lost.t_s == pytest.approx(2.599) and lost.alerts[0].t_s == pytest.approx(2.599)
    assert lost.alerts[0].device_time_s == pytest.approx(9.599)
    # the device restarts its clock: t_s carries on by the host's arrival times, never back
    p.set_source_state(SourceState.STREAMING, 2.6)
    blk = FrameBlock(DEV.info, np.zeros((n, 16, 8, 2), np.int16), np.arange(n), np.arange(n) * 1000,
                     host[-1] + 3.0 + np.arange(n) * 1e-3)
    again = p.process(blk)
    assert again[0].t_s == pytest.approx(0.099 + 3.0 + 0.024)
    assert again[0].device_time_s == pytest.approx(0.024)


def test_a_replay_keeps_the_logs_own_timeline_when_it_seeks():
    p = Pipeline(DEV, CURVE, CLASSES)
    p.set_time_origin(7.0, seekable=True)  # the log's first frame was at device time 7 s
    for start_s in (10.0, 8.0):  # play from 3 s, then seek back to 1 s
        t_us = (np.arange(100) * 1000 + start_s * 1e6).astype(np.uint64)
        blk = FrameBlock(DEV.info, np.zeros((100, 16, 8, 2), np.int16), np.arange(100), t_us,
                         np.arange(100) * 1e-3)
        assert p.process(blk)[-1].t_s == pytest.approx(start_s - 7.0 + 0.099)


def test_connecting_and_stopped_are_no_data_without_a_false_alarm():
    p = Pipeline(DEV, CURVE, CLASSES)
    m = p.set_source_state(SourceState.CONNECTING, 0.0)
    assert not m.live and not m.alerts and not m.cues
    p.set_source_state(SourceState.DISCONNECTED, 1.0)
    m = p.set_source_state(SourceState.CONNECTING, 2.0)  # reconnecting: still lost
    assert [a.kind for a in m.alerts] == ["sensor_lost"]
    m = p.set_source_state(SourceState.STOPPED, 3.0)
    assert not m.live and not m.alerts and not m.cues
    assert [(e.kind, e.active) for e in m.edges] == [("sensor_lost", False)]


def test_a_device_declaring_another_scale_is_reported_not_adopted():
    """Conversion stays with the device file (its sensitivities were calibrated with its ADC)."""
    import dataclasses

    e = np.full((16, 8), 30.0)
    counts = film_counts(DEV, CURVE.force_ratio(e), vibration_force_n(1500, RATE, 0.2, 0.05))
    blk = as_block(DEV, counts)
    ref = Pipeline(DEV, CURVE, CLASSES).process(blk)[-1]
    f32 = tuple(float(np.float32(v)) for v in DEV.info.volts_per_count)  # the wire's float32
    for info, mismatch in ((dataclasses.replace(DEV.info, volts_per_count=f32), None),
                           (dataclasses.replace(DEV.info, volts_per_count=(5 / 32768, 5 / 32768),
                                                pitch_mm=2.5, device_id="emu"), "emu declares")):
        p = Pipeline(DEV, CURVE, CLASSES)
        m = p.process(FrameBlock(info, blk.counts, blk.seq, blk.device_time_us, blk.host_time_s))[-1]
        assert np.array_equal(m.modulus_kpa, ref.modulus_kpa) and m.info == DEV.info
        if mismatch is None:
            assert p.device_mismatch is None
        else:
            assert mismatch in p.device_mismatch and "volts_per_count" in p.device_mismatch
            assert "pitch 2.5 mm (file 1 mm)" in p.device_mismatch and "\n" not in p.device_mismatch


def test_runs_on_the_emulators_synthetic_signal_and_reports_its_description():
    from devices.emulator import SyntheticGenerator, default_info

    info = default_info()
    n = 1500
    counts = SyntheticGenerator(info, seed=3).generate(n)
    seq = np.arange(n, dtype=np.uint32)
    p = Pipeline(DEV, CURVE, CLASSES)
    maps = p.process(FrameBlock(info, counts, seq, seq.astype(np.uint64) * 1000, seq / 1000.0))
    assert len(maps) == n // p.hop_frames and "volts_per_count" in p.device_mismatch
    # a pure vibration about zero force: in contact only on hops where its mean is positive
    last = max(maps[-int(0.2 * RATE) // p.hop_frames:], key=lambda m: int((m.flag == Flag.OK).sum()))
    ok = last.flag == Flag.OK
    assert ok.sum() > 20
    r, c = np.unravel_index(np.nanargmax(np.where(ok, last.modulus_kpa, np.nan)), ok.shape)
    assert 8 <= r <= 11 and 3 <= c <= 4  # the generator's bump: 60 % along, mid width


def test_a_stream_that_joins_a_closed_jaw_reads_the_next_grasp_in_full():
    """Started mid-grasp, the films cannot know the load already on (it reads as zero); after the
    release the force would read below zero: it restarts at zero, so the next grasp, and its
    overforce, read in full (not ten seconds of leak later)."""
    n = int(9 * RATE)
    per_taxel = squeeze_force_n(n, RATE, 14.0 / 128, period_s=3.0)  # 0 -> 14 N -> 0 every 3 s
    counts = film_counts(DEV, CURVE.force_ratio(np.full((16, 8), 30.0)), per_taxel, noise_counts=1.0)
    whole = Pipeline(DEV, CURVE, CLASSES).process(counts)
    late = Pipeline(DEV, CURVE, CLASSES).process(counts[int(1.5 * RATE):])  # joins at the peak
    peak = max(m.grasp_force_n for m in whole)
    assert peak == pytest.approx(14.0, rel=0.03)
    second = [m.grasp_force_n for m in late if m.t_s > 2.5]  # the grasps after the first release
    assert max(second) == pytest.approx(peak, rel=0.03)
    assert any(e.kind == "overforce" and e.active for m in late if m.t_s > 2.5 for e in m.edges)


def test_every_map_field_is_set_and_equals_the_dataclasss_own_construction():
    import dataclasses

    from feedback.types import TactileMap

    pipe = Pipeline()
    gen = SyntheticGenerator(default_info(), seed=3)
    maps = pipe.process(gen.generate(300))
    names = {f.name for f in dataclasses.fields(TactileMap)}
    for m in maps:
        assert set(vars(m)) == names  # TactileMap.of_fields leaves none to a class default
        assert TactileMap(**vars(m)) == m
