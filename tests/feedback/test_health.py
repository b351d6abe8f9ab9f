"""Sensor health (feedback/health.py): faults found from the signals alone, masked, alerted; clean tissue never.

The frames are the tissue simulator's (sim/, which knows nothing of the checks) with
faults injected by devices/sensor_faults.py; the shipped calibration's equilibration
is applied, as the pipeline applies it to frames of the simulated device.
"""

import numpy as np
import pytest

from devices.sensor_faults import FaultedGenerator, SensorFault
from feedback.calibration import load_calibration
from feedback.health import HealthSettings, TaxelFault
from feedback.pipeline import Pipeline, PipelineSettings
from feedback.types import NO_CLASS, Flag
from sim import defaults
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom
from tests.feedback.health_reference import _ewma, _latch, _runs

GRASP_S = GraspProfile().period_s  # 2.8 s: open, close, hold with a vibration, release


def device(equilibrated=True):
    config = defaults.device_config()
    eq = load_calibration(defaults.calibration_path()).equilibration
    return eq.equilibrated(config) if equilibrated else config


def simulate(tissue, position, seconds, faults=(), seed=0, equilibrated=True, block=1000, settings=None):
    """Maps of a grasping simulator with ``faults``, fed ``block`` frames at a time."""
    sim = TissueSimulator.for_device(load_phantom(tissue), None, profile=GraspProfile(), seed=seed,
                                     position_mm=position)
    gen = FaultedGenerator(sim, [SensorFault.parse(f) for f in faults], seed=seed)
    p = Pipeline(device(equilibrated), settings=settings)
    maps = []
    for _ in range(int(seconds * 1000) // block):
        maps += p.process(gen.generate(block))
    return p, maps


def first_found(maps, row, col):
    for m in maps:
        if m.sensor_fault[row, col]:
            return m.t_s, TaxelFault(int(m.sensor_fault[row, col])), int(m.sensor_fault_films[row, col])
    return None


def faults_at(maps):
    return {(int(r), int(c)) for m in maps for r, c in np.argwhere(m.sensor_fault != 0)}


# one of each kind, on taxels inside, on the rim and at a corner, some from the start, some later,
# some growing slowly; (fault, expected kind, films bit mask, latest find in grasps after the onset)
CASES = [
    ("dead:3,3,total", TaxelFault.DEAD, 0b10, 0.5),
    ("dead=rail:0,0,rigid+4", TaxelFault.DEAD, 0b01, 0.5),
    ("stuck:5,2+5", TaxelFault.STUCK, 0b11, 0.5),
    ("noisy=5:8,6,rigid", TaxelFault.NOISY, 0b01, 1.0),
    ("gain=1.3:10,3,rigid", TaxelFault.GAIN, 0b01, 1.0),
    ("gain=1.3:12,5,total+3", TaxelFault.GAIN, 0b10, 1.5),
    ("gain=0.75:2,6,rigid+6~5", TaxelFault.GAIN, 0b01, 3.0),
    ("intermittent=0.2:14,1,total@0.7+2", TaxelFault.INTERMITTENT, 0b10, 1.0),
    ("noisy=8:15,7,total+4~4", TaxelFault.NOISY, 0b10, 3.0),
]


@pytest.fixture(scope="module")
def faulty_run():
    return simulate("liver-with-tumour", (45, 15), 8 * GRASP_S, [c[0] for c in CASES])


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_each_fault_is_found_within_a_few_grasps_and_named(faulty_run, case):
    spec, kind, films, grasps = case
    f = SensorFault.parse(spec)
    found = first_found(faulty_run[1], f.row, f.col)
    assert found is not None, f"{spec} never found"
    t_s, got, bits = found
    assert t_s >= f.at_s  # never before it happened
    assert (t_s - f.at_s) / GRASP_S <= grasps, f"{spec} found {t_s - f.at_s:.1f} s after its onset"
    last = faulty_run[1][-1]
    assert TaxelFault(int(last.sensor_fault[f.row, f.col])) is kind and int(last.sensor_fault_films[f.row, f.col]) == films
    assert got is kind or kind is TaxelFault.DEAD  # a dead film may be flagged intermittent for its first second


def test_no_other_taxel_is_flagged_and_masked_taxels_count_nowhere(faulty_run):
    p, maps = faulty_run
    truth = {(SensorFault.parse(c[0]).row, SensorFault.parse(c[0]).col) for c in CASES}
    assert faults_at(maps) <= truth
    m = maps[-1]
    masked = m.sensor_fault != 0
    assert masked.sum() == len(truth)
    assert (m.flag[masked] == Flag.SENSOR_FAULT).all() and (m.class_index[masked] == NO_CLASS).all()
    for a in (m.modulus_kpa, m.force_ratio, m.total_force_n, m.rigid_force_n):
        assert np.isnan(a[masked]).all()
    assert not m.contact[masked].any() and not m.held[masked].any()
    # the rail-dead film reads full scale: an overforce until it is found (1 s), none once it is masked
    in_grasp = [x for x in maps if x.t_s > 6 and np.nansum(x.total_force_n) > 1.0]
    assert in_grasp and max(abs(x.grasp_force_n - np.nansum(np.maximum(x.total_force_n, 0))) for x in in_grasp) < 1e-9
    assert not any(a.kind == "overforce" for x in maps if x.t_s > 6 for a in x.alerts)


def test_the_taxel_fault_alert_names_the_taxels_with_edges(faulty_run):
    _, maps = faulty_run
    edges = [e for m in maps for e in m.edges if e.kind == "taxel_fault"]
    assert edges and edges[0].state.value == "raised" and edges[0].t_s < 1.5
    active = maps[-1].alerts
    alert = next(a for a in active if a.kind == "taxel_fault")
    assert set(alert.taxels) == {tuple(t) for t in np.argwhere(maps[-1].sensor_fault != 0).tolist()}
    assert "r3c3 dead" in alert.message and "r10c3 gain moved" in alert.message
    assert alert.value == len(alert.taxels)


@pytest.mark.parametrize(("tissue", "position", "equilibrated"), [
    ("liver-with-tumour", (20, 12), True),  # on the tumour: ratios differ at its edge for a reason
    ("artery-under-fat", (25, 15), True),  # a vessel
    ("liver-with-tumour", (4, 15), True),  # over the tissue's edge: part of the jaw touches nothing
    ("breast-carcinoma", (25, 15), True),
    ("liver-with-tumour", (45, 15), False),  # the device file's films only: 3 % film mismatch unequilibrated
])
def test_clean_tissue_never_raises_a_fault(tissue, position, equilibrated):
    _, maps = simulate(tissue, position, 12 * GRASP_S, equilibrated=equilibrated)
    assert faults_at(maps) == set()
    assert not any(m.drift_offset_counts.any() for m in maps)  # nor any drift compensated
    assert not any(e.kind == "taxel_fault" for m in maps for e in m.edges)


def test_a_fault_that_goes_clears_the_alert():
    sim = TissueSimulator.for_device(load_phantom("liver-with-tumour"), None, profile=GraspProfile(), seed=3,
                                     position_mm=(45, 15))
    counts = sim.generate(12000).copy()
    counts[1000:5000, 6, 4, 1] = 0  # the total film of r6c4 dead for 4 s, then back
    p = Pipeline(device())
    maps = [m for a in range(0, 12000, 700) for m in p.process(counts[a:a + 700])]
    edges = [(e.state.value, round(e.t_s, 2)) for m in maps for e in m.edges if e.kind == "taxel_fault"]
    assert [s for s, _ in edges] == ["raised", "cleared"]
    assert 1.9 <= edges[0][1] <= 2.4 and edges[1][1] > 5.0
    assert not maps[-1].sensor_fault.any()


def test_the_checks_do_not_depend_on_how_the_stream_is_cut():
    specs = ["noisy=5:8,6,rigid", "gain=1.3:10,3,rigid", "intermittent=0.2:14,1,total@0.7"]
    sim = TissueSimulator.for_device(load_phantom("liver-with-tumour"), None, profile=GraspProfile(), seed=0,
                                     position_mm=(45, 15))
    counts = FaultedGenerator(sim, [SensorFault.parse(f) for f in specs]).generate(10000)
    cuts = sorted({0, 10000, *np.random.default_rng(2).integers(1, 10000, 90).tolist()})
    whole = Pipeline(device()).process(counts)
    p = Pipeline(device())
    cut = [m for a, b in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(counts[a:b])]
    assert len(whole) == len(cut) and faults_at(whole) == {(8, 6), (10, 3), (14, 1)}
    for a, b in zip(whole, cut, strict=True):
        assert np.array_equal(a.sensor_fault, b.sensor_fault) and np.array_equal(a.sensor_fault_films,
                                                                                   b.sensor_fault_films)


def test_a_drifting_film_is_tracked_out_of_contact():
    _, maps = simulate("liver-with-tumour", (45, 15), 14 * GRASP_S, ["drift=4:9,1,rigid"])
    start = next(m for m in maps if m.t_s > 20)
    end = maps[-1]
    rate = (end.offset_counts - start.offset_counts) / (end.t_s - start.t_s)  # counts per second
    assert 3.0 < rate[0, 9, 1] < 5.0  # as injected
    others = np.delete(rate[0].ravel(), 9 * 8 + 1)
    # the rest stay under a third of it: an eighth of the drift reaches its neighbours (the offset is taken
    # against their mean) and the rim's release tails still settle into their constant share
    assert np.abs(others).max() < 1.3 and np.abs(rate[1]).max() < 1.3


@pytest.mark.parametrize("compensated", [False, True])
def test_a_drifting_total_film_is_tracked_while_its_drift_reads_as_a_contact(compensated):
    # 2 counts/s on a total film integrates into a force the signal stage reads as a contact of its own
    # within 10 s unless it is compensated (feedback/health_drift.py); its neighbours are out of contact
    # whenever the jaw opens, and that is when its offset is tracked, compensated or not (the tracked offset
    # is the raw counts' level, what the device history's drift rate is read from)
    settings = PipelineSettings(health=HealthSettings(drift_compensation=compensated))
    _, maps = simulate("liver-with-tumour", (45, 15), 18 * GRASP_S, ["drift=2:5,3,total+5"], settings=settings)
    late = [m for m in maps if m.t_s > 30]
    in_contact = sum(bool(m.contact[5, 3]) for m in late) / len(late)
    grasped = sum(bool(m.contact[5, 4]) for m in late) / len(late)  # its neighbour: the grasps' share
    if compensated:
        assert abs(in_contact - grasped) < 0.02
    else:
        assert in_contact > 0.95 > grasped + 0.1
    start = next(m for m in maps if m.t_s > 30)
    rate = (maps[-1].offset_counts - start.offset_counts) / (maps[-1].t_s - start.t_s)
    assert 1.4 < rate[1, 5, 3] < 2.4  # as injected, 2, less the smoothing's lag
    assert np.abs(np.delete(rate[1].ravel(), 5 * 8 + 3)).max() < 0.6


def test_the_vectorised_recurrences_equal_their_loops():
    rng = np.random.default_rng(1)
    x, seen = rng.normal(size=(700, 3)), rng.random((700, 3)) < 0.6
    e, ref = np.array([0.5, -1.0, 2.0]), []
    prev = e.copy()
    for j in range(700):
        prev = prev + 0.05 * seen[j] * (x[j] - prev)
        ref.append(prev.copy())
    assert np.allclose(_ewma(x, seen, 0.05, e), ref)
    ref, prev = [], e.copy()  # every hop seen: the filter's path
    for j in range(700):
        prev = prev + 0.05 * (x[j] - prev)
        ref.append(prev.copy())
    assert np.allclose(_ewma(x, np.ones((700, 3), bool), 0.05, e), ref)
    cond = rng.random((50, 2)) < 0.7
    run, r = [], np.array([3.0, 0.0])
    for j in range(50):
        r = np.where(cond[j], r + 1, 0)
        run.append(r)
    assert np.array_equal(_runs(cond, np.array([3.0, 0.0])), run)
    on, off = rng.random((80, 2)) < 0.1, rng.random((80, 2)) < 0.1
    state, s = [], np.array([True, False])
    for j in range(80):
        s = np.where(on[j], True, np.where(off[j], False, s))
        state.append(s)
    assert np.array_equal(_latch(on, off, np.array([True, False])), state)
    # a hop at a time (a live block's one hop takes a shorter path): the same answers, of the same types
    r, s = np.array([3.0, 0.0]), np.array([True, False])
    for j in range(80):
        r, s = _runs(cond[j % 50:j % 50 + 1], r)[-1], _latch(on[j:j + 1], off[j:j + 1], s)[-1]
        assert np.array_equal(s, state[j]) and s.dtype == bool
        if j < 50:
            assert np.array_equal(r, run[j]) and r.dtype == np.float64


def test_the_fast_median_is_numpys():
    from tests.feedback.health_reference import _nanmedian

    rng = np.random.default_rng(0)
    a = rng.normal(size=(30, 8, 16, 8))
    a[rng.random(a.shape) < 0.4] = np.nan
    a[0, :, 0, 0] = np.nan  # no value at all: NaN
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanmedian(a, axis=1)
    assert np.allclose(_nanmedian(a, 1), want, equal_nan=True)
    b = np.where(a[:, :, 3, 3] > 1, np.nan, a[:, :, 3, 3])
    assert np.allclose(_nanmedian(b, 1, keepdims=True), np.nanmedian(b, 1, keepdims=True), equal_nan=True)


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (1, 8), (2, 5), (3, 3)])
def test_arrays_without_an_inside_are_checked_without_error(shape):
    """A 2 x 2 board has only corners, a 1 x 8 one no inside: every check runs (found on a board's sniff test)."""
    from feedback.health import HealthMonitor

    rows, cols = shape
    mon = HealthMonitor(rows, cols, 2, 0.025)
    rng = np.random.default_rng(0)
    k = 200
    d3 = rng.chisquare(20, (k, 2, rows * cols)) * 20.0
    d3[:, 1, 0] = 0.0  # the first taxel's total film flat at 0: dead
    mean = rng.normal(0, 1, (k, 2, rows * cols))
    mean[:, 1, 0] = 0.0
    ratio = np.full((k, rows, cols), 0.3) * rng.uniform(0.95, 1.05, (k, rows, cols))
    h = mon.update(d3, mean, 25, ratio, np.ones((k, rows, cols), bool), np.ones((k, rows, cols)),
                   np.ones((k, rows, cols), bool))
    assert h.fault.shape == (k, rows, cols)
    if rows * cols > 2:  # most films vary: the flat one is dead
        assert h.fault[-1, 0, 0] == TaxelFault.DEAD


def test_median_of_planes_is_numpys_median():
    """The films' median noise: np.median over each hop's plane, bit for bit, NaN and inf included."""
    from tests.feedback.health_reference import _median_of_planes

    rng = np.random.default_rng(3)
    for shape in [(1, 2, 16, 8), (40, 2, 16, 8), (3, 1, 5, 7), (2, 2, 1, 1), (4, 2, 2, 3)]:
        for trial in range(30):
            a = rng.normal(size=shape) ** 2 * rng.choice([1e-3, 1.0, 1e6])
            if trial % 3 == 0:
                a[rng.random(shape) < 0.05] = np.nan
            if trial % 5 == 0:
                a[rng.random(shape) < 0.5] = 0.0
            if trial % 7 == 0:
                a[rng.random(shape) < 0.05] = np.inf
            want = np.median(a, axis=(2, 3), keepdims=True)
            assert np.array_equal(_median_of_planes(a), want, equal_nan=True), (shape, trial)


def test_one_hop_smoothing_is_lfilters_step():
    """One hop, every taxel seen: the same numbers as the lfilter recursion the blocks of many hops take."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(4)
    for alpha in (1.0 / 80, 0.0125, 0.1, 0.5, 0.999):
        x = rng.normal(size=(1, 2, 16, 8)) * rng.uniform(0, 1e4, size=(1, 2, 16, 8))
        previous = rng.normal(size=(2, 16, 8)) * 100
        want = lfilter([alpha], [1.0, alpha - 1.0], x, axis=0, zi=((1.0 - alpha) * previous)[None])[0]
        assert np.array_equal(_ewma(x, np.ones(x.shape, bool), alpha, previous), want)
