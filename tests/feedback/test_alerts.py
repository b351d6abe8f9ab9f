"""Alert kinds, one at a time, on hop inputs whose answer is known; and the registry."""

import math
import re

import numpy as np
import pytest

from devices.errors import InvalidValueError
from devices.types import SourceState
from feedback.alerts import (
    AlertContext,
    AlertKind,
    AlertMonitor,
    AlertSettings,
    HopInputs,
    alert_kind,
    alert_kinds,
    sounds,
)
from feedback.alerts.overforce import OverforceSettings
from feedback.alerts.stiff_spot import StiffSpotSettings
from feedback.alerts.vessel import VesselSettings
from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.device_config import load_device_config
from feedback.pipeline import Pipeline
from feedback.types import AlertState, Flag
from tests.feedback.synth import film_counts

SHAPE = (16, 8)
HOP_S = 0.025
CTX = AlertContext(hop_s=HOP_S, pitch_mm=1.0, hardest_class=3, hardest_name="hard",
                   modulus_range_kpa=(4.0, 1000.0))


def hops(k: int, t0: float = 0.0, grasp=0.0, force=None, contact=True, modulus=np.nan, lo=None,
         flag=Flag.OK, klass=0, hop_s: float = HOP_S) -> HopInputs:
    """k hops of known inputs; scalars broadcast, arrays are (k, rows, cols) or (rows, cols)."""

    def grid(v, dtype=float):
        a = np.asarray(v, dtype=dtype)
        return np.broadcast_to(a, (k, *SHAPE)).copy() if a.ndim < 3 else a.astype(dtype)

    modulus = grid(modulus)
    flag = grid(flag, np.int8)
    flag = np.where(np.isfinite(modulus) | (flag != Flag.OK), flag, Flag.NO_READING).astype(np.int8)
    t = t0 + hop_s * np.arange(1, k + 1)
    return HopInputs(t, t + 100.0, np.broadcast_to(np.asarray(grasp, float), (k,)).copy(),
                     grid(0.05 if force is None else force), grid(contact, bool), modulus,
                     modulus * 0.97 if lo is None else grid(lo), flag, grid(klass, np.int8))


def edges_of(updates, kind=None):
    return [e for u in updates for e in u.edges if kind is None or e.kind == kind]


def number(text: str) -> float:
    """The first number in a message."""
    return float(re.search(r"-?\d+(?:\.\d+)?", text).group())


# ------------------------------------------------------------------ registry

def test_every_kind_is_registered_with_what_it_needs_and_unknown_names_are_errors():
    names = [k.name for k in alert_kinds()]
    assert names[0] == "overforce" and set(names) == {"overforce", "vessel", "sensor_lost", "stiff_spot",
                                                    "stiff_tissue", "buried_lump", "taxel_fault"}
    for kind in alert_kinds():
        assert issubclass(kind, AlertKind) and alert_kind(kind.name) is kind
        kind.Settings()  # every threshold has a default
        assert kind.severity in ("alarm", "notice")
        assert (kind.cue is None) == (kind.severity == "notice")  # alarms sound, notices do not
    with pytest.raises(InvalidValueError, match="unknown alert kind 'hard_inclusion'.*stiff_spot"):
        alert_kind("hard_inclusion")
    with pytest.raises(InvalidValueError, match="unknown alert kind 'overforse'"):
        AlertSettings(overforse=OverforceSettings())
    with pytest.raises(InvalidValueError, match="OverforceSettings"):
        AlertSettings(overforce=StiffSpotSettings())


def test_each_sound_has_its_own_pitch():
    """Cues are told apart by ear (and by the audio test's FFT): no two sounds start on one pitch."""
    first = {name: s.notes[0].freq_hz for name, s in sounds().items()}
    assert set(first) == {"overforce", "vessel", "sensor_lost", "sensor_back", "stiff_spot", "buried_lump", "taxel_fault"}
    assert len(set(first.values())) == len(first), first
    tone_range = (220.0, 880.0)  # the continuous tone's pitches: a cue that starts inside it
    for name in ("vessel", "stiff_spot", "buried_lump", "taxel_fault"):  # ... would be heard as the tone moving
        assert not tone_range[0] <= first[name] <= tone_range[1], name


def test_bad_settings_name_the_setting():
    with pytest.raises(InvalidValueError, match="off_n"):
        OverforceSettings(on_n=10.0, off_n=12.0)
    with pytest.raises(InvalidValueError, match="contrast_off"):
        StiffSpotSettings(contrast_off=0.9)
    with pytest.raises(InvalidValueError, match="min_rate_hz"):
        VesselSettings(min_rate_hz=3.0, max_rate_hz=1.0)
    with pytest.raises(InvalidValueError, match="on_s"):
        StiffSpotSettings(on_s=float("nan"))
    assert OverforceSettings().with_limit(15.0) == OverforceSettings(15.0, 12.5)


# ------------------------------------------------------------------ overforce

def test_overforce_raises_at_the_limit_and_clears_below_the_clear_level_saying_what_happened():
    ctx = AlertContext(hop_s=0.5)  # a message while raised follows the force at most every 0.25 s
    mon = AlertMonitor(AlertSettings(overforce=OverforceSettings(12.0, 10.0)), ctx)
    forces = [11.9, 12.0, 11.0, 10.0, 9.99, 11.5, 12.5]
    ups = mon.update(hops(len(forces), grasp=forces, hop_s=0.5))
    on = [any(a.kind == "overforce" for a in u.active) for u in ups]
    assert on == [False, True, True, True, False, False, True]
    edges = edges_of(ups, "overforce")
    assert [(e.state, e.value) for e in edges] == [(AlertState.RAISED, 12.0), (AlertState.CLEARED, 9.99),
                                                   (AlertState.RAISED, 12.5)]
    assert edges[0].message == "grasp force 12.0 N, above the 12 N limit"
    assert edges[1].message == "grasp force back to 10.0 N, below 10 N"
    assert ups[2].active[0].message == "grasp force 11.0 N, not yet below 10 N (limit 12 N)"
    assert edges[0].t_s == pytest.approx(1.0) and edges[0].device_time_s == pytest.approx(101.0)


def test_new_settings_take_effect_at_the_next_hop():
    mon = AlertMonitor(AlertSettings(), CTX)
    assert not edges_of(mon.update(hops(3, grasp=9.0)))
    mon.configure(AlertSettings(overforce=OverforceSettings().with_limit(8.0)))
    assert [e.kind for e in edges_of(mon.update(hops(1, grasp=9.0)))] == ["overforce"]


# ------------------------------------------------------------------ stiff spot

@pytest.mark.parametrize("modulus_kpa", [5.0, 20.0, 100.0, 400.0])
def test_uniform_tissue_of_any_stiffness_never_raises_a_stiff_spot(modulus_kpa):
    rng = np.random.default_rng(int(modulus_kpa))
    m = modulus_kpa * rng.lognormal(0.0, 0.1, (200, *SHAPE))  # 10 % scatter taxel to taxel
    mon = AlertMonitor(AlertSettings(), CTX)
    assert not edges_of(mon.update(hops(200, modulus=m, klass=np.where(m > 80, 3, 1))), "stiff_spot")


def _disc(value_kpa, background_kpa=15.0, centre=(9, 3), radius=1.6):
    r, c = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    inside = (r - centre[0]) ** 2 + (c - centre[1]) ** 2 <= radius ** 2
    return np.where(inside, value_kpa, background_kpa), inside


def test_stiff_spot_raises_on_a_stiffer_region_naming_contrast_and_place():
    m, inside = _disc(42.0)
    mon = AlertMonitor(AlertSettings(), CTX)
    ups = mon.update(hops(10, modulus=m))
    (edge,) = edges_of(ups, "stiff_spot")
    assert edge.state is AlertState.RAISED and edge.t_s == pytest.approx(4 * HOP_S)  # on_s = 0.1 s
    assert edge.value == pytest.approx(2.8)
    assert edge.message.startswith("stiff spot: 2.8x the surrounding 15 kPa, 9 taxels at rows 8-10, cols 2-4")
    assert set(edge.taxels) == set(map(tuple, np.argwhere(inside)))
    assert (9, 3) in edge.taxels  # the centre


def test_stiff_spot_needs_the_contrast_an_area_and_a_surrounding():
    mon = AlertMonitor(AlertSettings(), CTX)
    m, _ = _disc(28.0)  # 1.9x: below the 2x contrast
    assert not edges_of(mon.update(hops(20, modulus=m)), "stiff_spot")
    one = np.full(SHAPE, 15.0)
    one[4, 4] = 150.0  # one odd taxel (a faulty one?) is no region
    assert not edges_of(mon.update(hops(20, modulus=one)), "stiff_spot")
    m, inside = _disc(60.0)
    lonely = np.where(inside, True, False)  # nothing around it is in contact: no contrast to read
    assert not edges_of(mon.update(hops(20, modulus=m, contact=lonely)), "stiff_spot")
    lo = np.where(inside, 25.0, 14.0)  # interval floors below 2x: the contrast is not certain
    assert not edges_of(mon.update(hops(20, modulus=m, lo=lo)), "stiff_spot")


def test_stiff_spot_hysteresis_per_taxel_and_in_time():
    st = StiffSpotSettings(on_s=0.05, off_s=0.1)
    mon = AlertMonitor(AlertSettings(stiff_spot=st), CTX)
    on, _ = _disc(40.0)
    mid, _ = _disc(27.0)  # 1.8x: keeps a marked region, does not start one
    off, _ = _disc(21.0)  # 1.4x
    seq = np.stack([on] * 2 + [mid] * 5 + [off] * 4 + [mid] * 4)
    ups = mon.update(hops(len(seq), modulus=seq))
    states = [(i, e.state) for i, u in enumerate(ups) for e in u.edges]
    assert states == [(1, AlertState.RAISED), (10, AlertState.CLEARED)]
    cleared = edges_of(ups, "stiff_spot")[1]
    assert cleared.value == pytest.approx(1.4) and "now 1.4x the surrounding 15 kPa" in cleared.message


def test_out_of_range_readings_count_at_the_edge_of_the_range_as_a_bound():
    """A carcinoma in fat that reads 'softer than measurable': the contrast is at least range-floor based."""
    m, inside = _disc(25.0, background_kpa=np.nan)
    flag = np.where(inside, Flag.OK, Flag.SOFTER_THAN_MEASURABLE)
    mon = AlertMonitor(AlertSettings(), CTX)
    (edge,) = edges_of(mon.update(hops(10, modulus=m, flag=flag)), "stiff_spot")
    assert edge.value == pytest.approx(25.0 / 4.0)
    assert "at least 6.2x the surrounding (softer than 4.0 kPa)" in edge.message


def test_a_stiff_region_up_to_half_the_contact_keeps_its_centre():
    """The surrounding is the tissue outside the candidates: a big inclusion does not raise its own baseline."""
    m, inside = _disc(80.0, centre=(8, 4), radius=3.6)  # ~40 of 128 taxels
    mon = AlertMonitor(AlertSettings(), CTX)
    (edge,) = edges_of(mon.update(hops(10, modulus=m)), "stiff_spot")
    assert (8, 4) in edge.taxels and len(edge.taxels) == inside.sum()


# ------------------------------------------------------------------ stiff tissue

def test_stiff_tissue_is_a_silent_notice_when_the_whole_contact_is_hard():
    mon = AlertMonitor(AlertSettings(), CTX)
    ups = mon.update(hops(40, modulus=110.0, klass=3))
    (edge,) = edges_of(ups)
    assert edge.kind == "stiff_tissue" and alert_kind("stiff_tissue").severity == "notice"
    assert edge.message == "stiff tissue: 128 of 128 contacted taxels read hard (median 110 kPa)"
    assert edge.value == pytest.approx(110.0)
    m = np.full(SHAPE, 110.0)
    m[:4] = 40.0
    ups = mon.update(hops(40, modulus=m, klass=np.where(m > 80, 3, 2)))
    (edge,) = edges_of(ups)
    assert edge.state is AlertState.CLEARED and edge.message.startswith("stiff tissue cleared: 96 of 128")


# ------------------------------------------------------------------ sensor lost

def test_sensor_lost_clears_the_others_as_unknown_and_only_the_source_clears_it():
    mon = AlertMonitor(AlertSettings(), CTX)
    mon.update(hops(2, grasp=20.0))
    upd = mon.set_sensor_lost(True, 1.0, 101.0, "stalled")
    assert [a.kind for a in upd.active] == ["sensor_lost"] and upd.active[0].message == "sensor lost: stalled"
    assert [(e.kind, e.state.value, e.message) for e in upd.edges] == [
        ("overforce", "cleared", "overforce: unknown while the sensor is lost"),
        ("sensor_lost", "raised", "sensor lost: stalled")]
    assert math.isnan(upd.edges[0].value)
    mon.reset()  # a new stream does not find the sensor
    assert mon.sensor_lost
    upd = mon.set_sensor_lost(False, 3.0, 103.0)
    assert not upd.active and upd.edges[0].message == "sensor back"


def test_hops_at_once_equal_hop_by_hop():
    """The pipeline hands blocks of k hops: the alerts do not depend on how the hops are grouped."""
    rng = np.random.default_rng(7)
    k = 600
    m = rng.uniform(10.0, 30.0, (k, *SHAPE))
    on = (np.arange(k) // 40) % 2 == 1
    m[on, 5:8, 3:6] *= rng.uniform(1.5, 3.0, (on.sum(), 3, 3))
    flag = np.where(rng.random(m.shape) < 0.05, int(Flag.NO_READING), 0).astype(np.int8)
    t = np.arange(k) * HOP_S
    force = 0.05 * (1 + 0.2 * np.sin(2 * np.pi * 1.3 * t))[:, None, None] * np.ones((k, *SHAPE))
    force[:, 2:5] *= 1 + 0.1 * np.sin(2 * np.pi * 1.3 * t)[:, None, None]
    grasp = 11.0 + 2.0 * np.sin(np.arange(k) / 4.0)
    m = np.where(flag == Flag.OK, m, np.nan)
    whole = hops(k, grasp=grasp, force=force, modulus=m, flag=flag, klass=np.where(m > 80, 3, 1))
    one = AlertMonitor(AlertSettings(), CTX)
    many = AlertMonitor(AlertSettings(), CTX)
    a = many.update(whole)
    b = []
    cuts = [0, *sorted(set(rng.integers(1, k, 60).tolist())), k]
    for i, j in zip(cuts[:-1], cuts[1:], strict=True):
        b += one.update(HopInputs(*(None if getattr(whole, f) is None else getattr(whole, f)[i:j]
                                    for f in HopInputs.__dataclass_fields__)))
    assert a == b
    assert {e.kind for e in edges_of(a)} >= {"overforce", "stiff_spot", "vessel"}


# ------------------------------------------------------------------ vessel

def _band_forces(k, rate_hz=1.2, pulse=0.06, band=slice(6, 10), jaw_n=6.0, hop_s=HOP_S, still=False,
                 common=0.0, creep=0.0, seed=0, vibration=0.25):
    """Per-hop taxel forces under a held jaw force: a band carrying more, pulsing (or not) at ``rate_hz``.

    Force control: the band's gain comes out of the rest of the jaw. ``common`` adds a pulse of the
    whole jaw (every taxel alike), ``creep`` a slow exponential change of the band's share (a
    viscoelastic band settling), ``vibration`` the 10 Hz grasp vibration.
    """
    t = np.arange(1, k + 1) * hop_s
    share = np.ones(SHAPE)
    share[band] = 8.0
    wave = np.zeros(k) if still else pulse * np.sin(2 * np.pi * rate_hz * t)
    wave = wave + creep * np.exp(-t / 0.8)
    s = np.broadcast_to(share, (k, *SHAPE)).copy()
    s[:, band] *= (1 + wave)[:, None, None]
    s /= s.sum(axis=(1, 2), keepdims=True)
    jaw = jaw_n * (1 + vibration * np.sin(2 * np.pi * 10.0 * t)) * (1 + common * np.sin(2 * np.pi * rate_hz * t))
    noise = np.random.default_rng(seed).normal(0.0, 1e-4, (k, *SHAPE))
    return s * jaw[:, None, None] + noise


def _vessel_edges(force, contact=True, ctx=CTX):
    mon = AlertMonitor(AlertSettings(), ctx)
    k = force.shape[0]
    return edges_of(mon.update(hops(k, grasp=force.sum(axis=(1, 2)), force=force, contact=contact,
                                    hop_s=ctx.hop_s)), "vessel")


@pytest.mark.parametrize("rate_hz", [0.75, 1.2, 2.0, 2.9])
def test_a_pulsing_band_raises_vessel_within_about_three_beats_with_its_rate(rate_hz):
    edges = _vessel_edges(_band_forces(int(8 / HOP_S), rate_hz))
    first = edges[0]
    assert first.state is AlertState.RAISED
    assert first.t_s <= 0.25 + max(3.0 / rate_hz, 1.0) + 0.5  # settle, three beats (1 s at least), 2 tests
    assert first.value == pytest.approx(60 * rate_hz, abs=4.0)
    assert f"pulse at {first.value:.0f}/min" in first.message
    rows = {r for r, _ in first.taxels}
    assert rows == {6, 7, 8, 9}, first.taxels  # the band, not the rest of the jaw
    assert len(edges) == 1  # and it stays raised while the pulse lasts


@pytest.mark.parametrize("case", ["still", "common", "creep", "slow", "fast", "noise"])
def test_no_vessel_without_a_band_pulsing_at_a_heart_rate(case):
    k = int(8 / HOP_S)
    force = {
        "still": lambda: _band_forces(k, still=True),  # a stiff band that does not pulse
        "common": lambda: _band_forces(k, still=True, common=0.1),  # the whole jaw pulses alike
        "creep": lambda: _band_forces(k, still=True, creep=0.2),  # the band's share settles slowly
        "slow": lambda: _band_forces(k, rate_hz=0.3),  # breathing, not a pulse
        "fast": lambda: _band_forces(k, rate_hz=6.0),  # tremor, not a pulse
        "noise": lambda: _band_forces(k, still=True) + np.random.default_rng(3).normal(0, 0.003, (k, *SHAPE)),
    }[case]()
    assert not _vessel_edges(force)


def test_vessel_clears_when_the_jaw_lets_go_and_needs_a_steady_grasp():
    k = int(6 / HOP_S)
    force = _band_forces(k)
    force[int(4 / HOP_S):] = 0.0  # released at 4 s
    contact = np.ones((k, *SHAPE), bool)
    contact[int(4 / HOP_S):] = False
    edges = _vessel_edges(force, contact)
    assert [e.state for e in edges] == [AlertState.RAISED, AlertState.CLEARED]
    assert 4.0 < edges[1].t_s <= 4.0 + 1.0 + 0.05  # off_s after the last positive test
    assert edges[1].message.startswith("vessel cleared: no steady grasp") and math.isnan(edges[1].value)


def test_vessel_works_at_another_hop_length():
    ctx = AlertContext(hop_s=0.05, pitch_mm=1.0)
    edges = _vessel_edges(_band_forces(int(8 / 0.05), 1.2, hop_s=0.05, vibration=0.0), ctx=ctx)
    assert edges and edges[0].value == pytest.approx(72, abs=4)


# ------------------------------------------------------------------ through the pipeline

def test_overforce_end_to_end_from_film_counts():
    """A squeeze of the whole jaw from 0 to 16 N and back raises and clears overforce once."""
    dev = load_device_config()
    curve = load_calibration()
    rate = dev.sample_rate_hz
    n = int(4 * rate)
    t = np.arange(n) / rate
    per_taxel = (16.0 / 128) * np.sin(np.pi * t / 4.0) ** 2
    counts = film_counts(dev, curve.force_ratio(np.full(SHAPE, 30.0)), per_taxel)
    pipe = Pipeline(dev, curve, load_classes())
    hop = pipe.hop_frames
    maps = pipe.process(counts)
    edges = [(i, e) for i, m in enumerate(maps) for e in m.edges if e.kind == "overforce"]
    assert [e.active for _, e in edges] == [True, False]
    (i_on, on), (i_off, off) = edges
    grasp = [m.grasp_force_n for m in maps]
    assert grasp[i_on - 1] < 12.0 <= grasp[i_on] == on.value
    assert grasp[i_off - 1] >= 10.0 > grasp[i_off] == off.value
    assert number(on.message) == pytest.approx(on.value, abs=0.05)
    assert number(off.message.split("to ", 1)[1]) == pytest.approx(off.value, abs=0.05)
    for i in (i_on, i_off):  # the grasp force is the true one (hop mean of the jaw force)
        k = int(round(maps[i].t_s * rate))
        assert grasp[i] == pytest.approx(128 * per_taxel[k - hop + 1:k + 1].mean(), rel=0.01)
    active = [m for m in maps if any(a.kind == "overforce" for a in m.alerts)]
    assert all(m.grasp_force_n >= 10.0 for m in active)


def test_frames_left_over_after_a_loss_do_not_raise_overforce_again():
    """Overforce, then the sensor is lost while frames are still queued: only sensor-lost stays,
    and its cue sounds (it must not be drowned by a repeating overforce cue)."""
    dev = load_device_config()
    curve = load_calibration()
    rate = dev.sample_rate_hz
    t = np.arange(int(3 * rate)) / rate
    per_taxel = (16.0 / 128) * np.minimum(t / 1.0, 1.0)  # squeeze to 16 N and hold
    counts = film_counts(dev, curve.force_ratio(np.full(SHAPE, 30.0)), per_taxel)
    pipe = Pipeline(dev, curve, load_classes())
    maps = pipe.process(counts[:2000])
    assert any(a.kind == "overforce" for a in maps[-1].alerts)
    lost = pipe.set_source_state(SourceState.DISCONNECTED, maps[-1].t_s + 0.01, "port gone")
    assert [a.kind for a in lost.alerts] == ["sensor_lost"]
    leftover = pipe.process(counts[2000:])
    assert leftover and not any(m.live for m in leftover)
    assert all([a.kind for a in m.alerts] == ["sensor_lost"] for m in leftover)
    cues = [c.sound for m in [lost, *leftover] for c in m.cues]
    assert "sensor_lost" in cues and "overforce" not in cues


def test_stiff_spot_hysteresis_at_once_equals_hop_by_hop():
    from tests.feedback.alert_regions_reference import _hysteresis

    rng = np.random.default_rng(2)
    for trial in range(200):
        k = int(rng.integers(1, 30))
        shape = (4, 3) if trial % 2 else (20, 20)  # short rows at once, long ones hop by hop
        on = rng.random((k, *shape)) < rng.random()
        keep = on | (rng.random((k, *shape)) < rng.random())
        if rng.random() < 0.3:
            keep = rng.random((k, *shape)) < 0.5  # on without keep
        prev = rng.random(shape) < 0.5
        want = np.empty_like(on)
        m = prev
        for i in range(k):
            m = on[i] | (keep[i] & m)
            want[i] = m
        assert np.array_equal(_hysteresis(on, keep, prev), want)


def test_stiff_spot_median_and_the_surround_from_one_sort_equal_numpy():
    from feedback.alerts.stiff_spot import _median
    from tests.feedback.alert_regions_reference import _quantile_sorted, _quantile_where

    rng = np.random.default_rng(3)
    for _ in range(300):
        v = rng.lognormal(3, 1, int(rng.integers(1, 12)))
        assert _median(v) == np.median(v)
        k = int(rng.integers(1, 6))
        value = rng.lognormal(3, 1, (k, 4, 3))
        usable = rng.random((k, 4, 3)) < rng.random()
        flat = np.sort(np.where(usable, value, np.inf).reshape(k, -1), axis=1)
        thr = 1.6 * _quantile_sorted(flat, usable.reshape(k, -1).sum(axis=1), 0.25)
        with np.errstate(invalid="ignore"):
            surround = usable & ~(value >= thr[:, None, None])
        got = _quantile_sorted(flat, surround.reshape(k, -1).sum(axis=1), 0.5)
        np.testing.assert_array_equal(got, _quantile_where(value, surround, 0.5))
