"""Drift compensation (feedback/health_drift.py) on real pipelines over the tissue simulator's frames.

Drifts are injected by devices/sensor_faults.py (and, for a drift whose rate grows, added
to the simulator's counts here); every run is compared with the same frames read with the
compensation off, or with the clean frames.
"""

import numpy as np
import pytest

import feedback.health_drift as health_drift
from devices.sensor_faults import FaultedGenerator, SensorFault
from feedback.health import HealthSettings, TaxelFault
from feedback.pipeline import Pipeline, PipelineSettings
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom
from tests.feedback.test_health import GRASP_S, device, faults_at

OFF = PipelineSettings(health=HealthSettings(drift_compensation=False))


def frames(seconds, faults=(), profile=None, tissue="liver-with-tumour", position=(45, 15), seed=0):
    sim = TissueSimulator.for_device(load_phantom(tissue), None, profile=profile or GraspProfile(), seed=seed,
                                     position_mm=position)
    return FaultedGenerator(sim, [SensorFault.parse(f) for f in faults], seed=seed).generate(int(seconds * 1000))


def read(counts, settings=None, block=1000):
    p = Pipeline(device(), settings=settings)
    return p, [m for a in range(0, len(counts), block) for m in p.process(counts[a:a + block])]


def open_jaw(maps, after_s):
    """The maps in the middle of each grasp cycle's open phase (the jaw off the tissue), after ``after_s``."""
    return [m for m in maps if m.t_s > after_s and 0.1 < m.t_s % GRASP_S < 0.2]


def neighbour(row, col):
    return row, col + 1 if col < 4 else col - 1


# (what is injected, the taxels it drifts, from when the open-jaw force is judged)
CASES = [
    (["drift=2:5,3,total"], [(5, 3)], 15),  # the --fault default
    (["drift=2:5,3,total+20"], [(5, 3)], 35),  # starts mid-session
    (["drift=-3:10,5,total"], [(10, 5)], 15),  # downwards
    (["drift=3:9,1,rigid"], [(9, 1)], 15),  # the rigid film
    (["drift=2:6,6"], [(6, 6)], 15),  # both films
    (["drift=2:5,3", "drift=2:5,4,total"], [(5, 3), (5, 4)], 15),  # two neighbours at once
    (["drift=10:12,2,total"], [(12, 2)], 15),
    (["drift=3:0,0,total"], [(0, 0)], 15),  # a corner: three neighbours, all of them its reference
]


@pytest.mark.parametrize("case", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_a_drifting_taxel_reads_no_force_with_the_jaw_open(case):
    faults, taxels, after_s = case
    counts = frames(60, faults)
    _, maps = read(counts)
    _, raw = read(counts, OFF)
    _, clean = read(frames(60))
    for r, c in taxels:
        got = max(max(abs(m.total_force_n[r, c]), abs(m.rigid_force_n[r, c])) for m in open_jaw(maps, after_s))
        was = max(max(abs(m.total_force_n[r, c]), abs(m.rigid_force_n[r, c])) for m in open_jaw(raw, after_s))
        assert got < 0.012, f"r{r}c{c} reads {got:.4f} N with the jaw open ({was:.4f} N uncompensated)"
        assert was > 3 * got
        assert not any(m.contact[r, c] for m in open_jaw(maps, after_s))
        # under the grasps it reads as its neighbours and as the clean stream: modulus, class, force
        nr, nc = neighbour(r, c)
        held = [(m, k) for m, k in zip(maps, clean, strict=True) if m.t_s > after_s and 1.0 < m.t_s % GRASP_S < 2.4]
        mod = np.array([m.modulus_kpa[r, c] for m, _ in held])
        assert np.nanmedian(np.abs(mod / np.array([m.modulus_kpa[nr, nc] for m, _ in held]) - 1)) < 0.05
        assert np.mean([m.class_index[r, c] == k.class_index[r, c] for m, k in held]) > 0.95
        force_error = np.array([m.total_force_n[r, c] - k.total_force_n[r, c] for m, k in held])
        assert np.abs(force_error).max() < 0.02  # of about 0.8 N
    assert faults_at(maps) == set()
    # no other taxel learnt anything, and those that did are the drifting films
    last = maps[-1].drift_offset_counts
    learnt = {(int(r), int(c)) for _, r, c in np.argwhere(last != 0)}
    assert learnt == set(taxels)


def test_a_drift_whose_rate_grows_is_followed():
    counts = frames(60).astype(np.float64)
    t = np.arange(len(counts)) / 1000.0
    counts[:, 7, 2, 1] += np.rint(0.5 * (4.0 / 60.0) * t * t)  # from 0 to 4 counts/s over the minute
    counts = counts.astype(np.int16)
    _, maps = read(counts)
    _, raw = read(counts, OFF)
    got = max(abs(m.total_force_n[7, 2]) for m in open_jaw(maps, 20))
    was = max(abs(m.total_force_n[7, 2]) for m in open_jaw(raw, 20))
    assert got < 0.012 and was > 0.05
    assert abs(maps[-1].drift_offset_counts[1, 7, 2] - 0.5 * (4.0 / 60.0) * 60 * 60) < 25  # 120 counts by then


# a grasp held for a minute after 20 s with the jaw open (the time to learn a drift)
HELD = GraspProfile(open_s=20.0, close_s=0.3, hold_s=60.0, release_s=0.3)
HOLD_START_S, HOLD_END_S = 20.3, 80.3


def held_force_check(maps, clean, drifting=(5, 3), rate_counts_per_s=2.0):
    """The minute's hold is read as without the drift: a clean taxel (every one but ``drifting``) as on the
    clean stream, the drifting one as the clean stream plus what its drift adds while its offset holds."""
    hold = [i for i, m in enumerate(maps) if HOLD_START_S < m.t_s < HOLD_END_S]
    end = hold[-1]  # 60 s into the hold
    r, c = drifting
    others = np.ones(maps[end].total_force_n.shape, bool)
    others[r, c] = False
    f, k = maps[end].total_force_n, clean[end].total_force_n
    assert np.nanmax(np.abs(f - k)[others]) < 0.002 * np.nanmax(k)
    # the drift since the offset last moved, integrated by the amplifier's inverse: r t^2 / (2 tau) counts
    frozen_s = maps[end].t_s - HOLD_START_S + 0.3
    npc = 1e-5 / 0.066  # N per count of the total film (device file)
    expected = rate_counts_per_s * frozen_s ** 2 / (2 * 2.0) * npc
    assert abs((f[r, c] - k[r, c]) - expected) < 0.25 * expected + 0.01
    offsets = np.array([maps[i].drift_offset_counts for i in hold])
    assert (offsets == offsets[0]).all()  # nothing learnt under the grasp


def test_a_held_grasp_is_not_eaten():
    clean_counts = frames(HOLD_END_S + 1, profile=HELD)
    _, clean = read(clean_counts)
    _, clean_off = read(clean_counts, OFF)
    for m, k in zip(clean, clean_off, strict=True):  # clean tissue: exactly as without the compensation
        assert np.array_equal(m.total_force_n, k.total_force_n, equal_nan=True)
        assert np.array_equal(m.rigid_force_n, k.rigid_force_n, equal_nan=True)
        assert not m.drift_offset_counts.any()
    held = [m.total_force_n[5, 3] for m in clean if HOLD_START_S + 1 < m.t_s < HOLD_END_S]
    assert min(held) > 0.03  # the grasp is held the whole minute (0.048 N on this taxel)
    _, maps = read(frames(HOLD_END_S + 1, ["drift=2:5,3,total"], profile=HELD))
    assert maps[-1].drift_offset_counts[1, 5, 3] > 30  # learnt while the jaw was open
    held_force_check(maps, clean)


def test_a_compensation_that_learns_under_contact_fails_the_held_grasp_check(monkeypatch):
    # what the held-grasp check is evidence of: the same learning let loose under a grasp (every hop,
    # its own force its excess, as an automatic baseline would) must be caught
    def learn_always(self, force_counts, contact, latched, contacts):
        self._established |= np.abs(force_counts) > self._band
        self._integral += np.where(self._established, self._gain * force_counts, 0.0)
        self._proportional = np.where(self._established, self._damping * force_counts, self._proportional)
        np.add(self._integral, self._proportional, out=self.offset)
        self.active = bool(self._established.any())
        return True

    _, clean = read(frames(HOLD_END_S + 1, profile=HELD), OFF)
    monkeypatch.setattr(health_drift.DriftCompensation, "learn", learn_always)
    _, maps = read(frames(HOLD_END_S + 1, ["drift=2:5,3,total"], profile=HELD))
    with pytest.raises(AssertionError):
        held_force_check(maps, clean)
    hold = [m.total_force_n[4, 3] for m in maps if HOLD_START_S + 1 < m.t_s < HOLD_END_S]
    assert hold[-1] < 0.5 * max(hold)  # it eats the grasp


def test_the_compensation_does_not_depend_on_how_the_stream_is_cut():
    counts = frames(30, ["drift=3:5,3,total", "drift=-2:11,6,rigid+4"])
    cuts = sorted({0, len(counts), *np.random.default_rng(5).integers(1, len(counts), 150).tolist()})
    _, whole = read(counts, block=len(counts))
    p = Pipeline(device())
    cut = [m for a, b in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(counts[a:b])]
    _, live = read(counts, block=25)  # the live path: one hop a block
    assert whole[-1].drift_offset_counts[1, 5, 3] > 0 > whole[-1].drift_offset_counts[0, 11, 6]
    for ms in (cut, live):
        assert len(ms) == len(whole)
        for a, b in zip(whole, ms, strict=True):
            assert np.array_equal(a.drift_offset_counts, b.drift_offset_counts)
            assert np.array_equal(a.total_force_n, b.total_force_n, equal_nan=True)



@pytest.mark.parametrize(("spec", "kind", "latest_s"), [
    ("drift=40:5,3,total", TaxelFault.DRIFT, 20.0),  # followed, but 30 mN behind: in contact with the jaw open
    ("drift=-25:9,6,rigid+10", TaxelFault.DRIFT, 35.0),
    ("drift=1000:7,4,total", TaxelFault.DEAD, 40.0),  # to the rail (32767) in 33 s: dead there
])
def test_a_drift_faster_than_the_compensation_follows_is_found_and_masked(spec, kind, latest_s):
    f = SensorFault.parse(spec)
    _, maps = read(frames(45, [spec]))
    found = next((m for m in maps if m.sensor_fault[f.row, f.col]), None)
    assert found is not None and f.at_s < found.t_s < latest_s, (spec, found and found.t_s)
    last = maps[-1]
    assert TaxelFault(int(last.sensor_fault[f.row, f.col])) is kind
    assert faults_at(maps) == {(f.row, f.col)}
    assert np.isnan(last.total_force_n[f.row, f.col]) and not last.contact[f.row, f.col]
