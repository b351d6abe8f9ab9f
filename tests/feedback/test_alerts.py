"""Alerts fire and clear at their thresholds, with hysteresis."""

import numpy as np
import pytest

from devices.errors import InvalidValueError
from feedback.alerts import AlertMonitor, AlertSettings, neighbour_median_kpa
from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.device_config import load_device_config
from feedback.pipeline import Pipeline
from feedback.types import AlertKind, Flag
from tests.feedback.synth import film_counts

SHAPE = (16, 8)
OK = np.zeros(SHAPE, dtype=np.int8)
CONTACT = np.ones(SHAPE, dtype=bool)
NONE = np.full(SHAPE, np.nan)


def kinds(update):
    return [a.kind for a in update.active]


def test_overforce_raises_at_on_and_clears_below_off():
    mon = AlertMonitor(AlertSettings(overforce_on_n=12.0, overforce_off_n=10.0), hop_s=1.0)
    cls = np.zeros(SHAPE, np.int8)
    seq = [(11.9, False, None), (12.0, True, True), (11.0, True, None), (10.0, True, None),
           (9.99, False, False), (11.5, False, None), (12.5, True, True)]
    for t, (force, active, edge) in enumerate(seq):
        upd = mon.update(float(t), force, NONE, cls, OK, CONTACT)
        assert (AlertKind.OVERFORCE in kinds(upd)) is active, (force, upd)
        edges = [e for e in upd.edges if e.kind is AlertKind.OVERFORCE]
        if edge is None:
            assert not edges
        else:
            assert len(edges) == 1 and edges[0].active is edge and edges[0].time_s == t
    assert upd.active[0].value == 12.5 and "12.5 N" in upd.active[0].message


def test_hard_inclusion_by_neighbour_factor_with_hysteresis():
    # one update a second: raise after 2 s of marked hops, clear after 3 s without
    st = AlertSettings(hard_factor_on=2.0, hard_factor_off=1.6, hard_on_s=2.0, hard_off_s=3.0)
    mon = AlertMonitor(st, hardest_class=None, hop_s=1.0)
    cls = np.zeros(SHAPE, np.int8)
    e = np.full(SHAPE, 20.0)

    def step(t, value):
        e[6, 3] = value
        return mon.update(float(t), 0.0, e, cls, OK, CONTACT)

    assert not step(0, 39.0).active  # 1.95x: below the raise factor
    assert not step(1, 41.0).active  # 2.05x, first hop
    upd = step(2, 41.0)  # second hop: raised
    assert kinds(upd) == [AlertKind.HARD_INCLUSION] and upd.active[0].taxels == ((6, 3),)
    assert step(3, 34.0).active  # 1.7x: above the clearing factor, stays
    assert step(4, 31.0).active  # 1.55x: not marked any more, off-count 1
    assert step(5, 31.0).active  # 2
    upd = step(6, 31.0)  # 3: cleared
    assert not upd.active and [x.active for x in upd.edges] == [False]


def test_hard_inclusion_by_hardest_class_needs_contact_and_reading():
    mon = AlertMonitor(AlertSettings(hard_on_s=1.0), hardest_class=3, hop_s=1.0)
    cls = np.zeros(SHAPE, np.int8)
    cls[2, 2] = 3
    e = np.full(SHAPE, 100.0)  # uniform: no neighbour contrast
    flag = OK.copy()
    flag[2, 2] = Flag.NO_READING
    assert not mon.update(0.0, 0.0, e, cls, flag, CONTACT).active
    assert not mon.update(1.0, 0.0, e, cls, OK, np.zeros(SHAPE, bool)).active
    assert mon.update(2.0, 0.0, e, cls, OK, CONTACT).active


def test_sensor_lost_clears_the_others_and_only_the_source_clears_it():
    mon = AlertMonitor(AlertSettings(), hop_s=1.0)
    mon.update(0.0, 20.0, NONE, np.zeros(SHAPE, np.int8), OK, CONTACT)
    upd = mon.set_sensor_lost(True, 1.0, "stalled")
    assert kinds(upd) == [AlertKind.SENSOR_LOST] and "stalled" in upd.active[0].message
    assert {(e.kind, e.active) for e in upd.edges} == {
        (AlertKind.OVERFORCE, False), (AlertKind.SENSOR_LOST, True)}
    mon.reset()
    assert kinds(mon.set_sensor_lost(True, 2.0)) == [AlertKind.SENSOR_LOST]
    upd = mon.set_sensor_lost(False, 3.0)
    assert not upd.active and upd.edges[0].kind is AlertKind.SENSOR_LOST


def test_neighbour_median_matches_brute_force():
    rng = np.random.default_rng(1)
    m = rng.uniform(1, 100, SHAPE)
    usable = rng.random(SHAPE) > 0.3
    med, count = neighbour_median_kpa(m, usable, 2)
    for r in range(16):
        for c in range(8):
            v = [m[i, j] for i in range(max(0, r - 2), min(16, r + 3))
                 for j in range(max(0, c - 2), min(8, c + 3)) if (i, j) != (r, c) and usable[i, j]]
            assert count[r, c] == len(v)
            if v:
                assert med[r, c] == pytest.approx(np.median(v))
            else:
                assert np.isnan(med[r, c])


def test_bad_alert_settings_name_the_setting():
    with pytest.raises(InvalidValueError, match="overforce_off_n"):
        AlertSettings(overforce_on_n=10.0, overforce_off_n=12.0)
    with pytest.raises(InvalidValueError, match="hard_factor"):
        AlertSettings(hard_factor_off=0.9)


def test_hard_inclusion_durations_are_seconds_counted_in_whole_hops():
    st = AlertSettings(hard_on_s=0.1, hard_off_s=0.3)
    assert st.hops(0.05) == (2, 6) and st.hops(0.025) == (4, 12)
    assert st.hops(0.04) == (3, 8)  # rounded up: never sooner than the duration
    assert st.hops(1.0) == (1, 1)  # at least one hop
    for bad in ({"hard_on_s": 0.0}, {"hard_off_s": -0.3}, {"hard_on_s": float("nan")}):
        with pytest.raises(InvalidValueError, match=next(iter(bad))):
            AlertSettings(**bad)
    with pytest.raises(InvalidValueError, match="hop_s"):
        AlertMonitor(st, hop_s=0.0)
    # the same seconds at two hop lengths: raised and cleared after the same time
    cls = np.zeros(SHAPE, np.int8)
    for hop_s in (0.05, 0.025):
        mon = AlertMonitor(st, hop_s=hop_s)
        e = np.full(SHAPE, 20.0)
        times = {}
        hop_ms = int(round(hop_s * 1000))
        for t_ms in range(hop_ms, 1001, hop_ms):
            t = t_ms / 1000
            e[6, 3] = 60.0 if 200 < t_ms <= 600 else 20.0  # marked from 0.2 s to 0.6 s
            for edge in mon.update(t, 0.0, e, cls, OK, CONTACT).edges:
                times[edge.active] = t
        assert times[True] == pytest.approx(0.2 + 0.1) and times[False] == pytest.approx(0.6 + 0.3)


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
    edges = [(i, e) for i, m in enumerate(maps) for e in m.edges if e.kind is AlertKind.OVERFORCE]
    assert [e.active for _, e in edges] == [True, False]
    (i_on, _), (i_off, _) = edges
    grasp = [m.grasp_force_n for m in maps]
    assert grasp[i_on - 1] < 12.0 <= grasp[i_on]
    assert grasp[i_off - 1] >= 10.0 > grasp[i_off]
    # and the grasp force is the true one (hop mean of the jaw force)
    for i in (i_on, i_off):
        k = int(round(maps[i].time_s * rate))
        assert grasp[i] == pytest.approx(128 * per_taxel[k - hop + 1:k + 1].mean(), rel=0.01)
    active = [m for m in maps if any(a.kind is AlertKind.OVERFORCE for a in m.alerts)]
    assert all(m.grasp_force_n >= 10.0 for m in active)


def test_frames_left_over_after_a_loss_do_not_raise_overforce_again():
    """Overforce, then the sensor is lost while frames are still queued: only sensor-lost stays,
    and its cue sounds (it must not be drowned by a repeating overforce cue)."""
    from devices.types import SourceState
    from feedback.types import CueKind

    dev = load_device_config()
    curve = load_calibration()
    rate = dev.sample_rate_hz
    t = np.arange(int(3 * rate)) / rate
    per_taxel = (16.0 / 128) * np.minimum(t / 1.0, 1.0)  # squeeze to 16 N and hold
    counts = film_counts(dev, curve.force_ratio(np.full(SHAPE, 30.0)), per_taxel)
    pipe = Pipeline(dev, curve, load_classes())
    maps = pipe.process(counts[:2000])
    assert any(a.kind is AlertKind.OVERFORCE for a in maps[-1].alerts)
    lost = pipe.set_source_state(SourceState.DISCONNECTED, maps[-1].time_s + 0.01, "port gone")
    assert [a.kind for a in lost.alerts] == [AlertKind.SENSOR_LOST]
    leftover = pipe.process(counts[2000:])
    assert leftover and not any(m.live for m in leftover)
    assert all([a.kind for a in m.alerts] == [AlertKind.SENSOR_LOST] for m in leftover)
    cues = [c.kind for m in [lost, *leftover] for c in m.cues]
    assert CueKind.SENSOR_LOST in cues and CueKind.OVERFORCE not in cues


def test_hops_at_once_equal_hop_by_hop_updates():
    """hard_taxels_hops + update_marked (the pipeline's path) give what update gives hop by hop."""
    rng = np.random.default_rng(7)
    k = 100
    modulus = rng.uniform(10.0, 30.0, (k, *SHAPE))
    on = (np.arange(k) // 20) % 2 == 1  # an inclusion that comes and goes (0.5 s at a time)
    modulus[on, 5:7, 3:5] *= rng.uniform(1.4, 2.6, (on.sum(), 2, 2))  # around both factors
    flag = np.where(rng.random(modulus.shape) < 0.05, int(Flag.NO_READING), 0).astype(np.int8)
    contact = rng.random(modulus.shape) < 0.95
    klass = np.where(modulus > 50.0, 2, 0).astype(np.int8)
    grasp = 11.0 + 2.0 * np.sin(np.arange(k) / 4.0)  # overforce raises and clears
    usable = contact & (flag == Flag.OK)
    median, count = neighbour_median_kpa(modulus, usable, AlertSettings().hard_radius_taxels)
    one, many = (AlertMonitor(AlertSettings(), hardest_class=2, hop_s=0.025) for _ in range(2))
    marks = many.hard_taxels_hops(modulus, klass, flag, contact, (median, count))
    seen = set()
    for i in range(k):
        a = one.update(0.025 * i, grasp[i], modulus[i], klass[i], flag[i], contact[i])
        b = many.update_marked(0.025 * i, grasp[i], modulus[i], marks[i])
        assert a == b
        seen.update((e.kind, e.active) for e in a.edges)
    assert {(AlertKind.OVERFORCE, True), (AlertKind.OVERFORCE, False),
            (AlertKind.HARD_INCLUSION, True), (AlertKind.HARD_INCLUSION, False)} <= seen
