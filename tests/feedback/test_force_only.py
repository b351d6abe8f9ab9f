"""A force-only sensor (one film per taxel) through the pipeline: forces, contact and alerts, never a modulus.

The expected forces, contact areas, centres of pressure and peaks are computed
here from the counts and the device file's numbers, apart from the pipeline.
"""

import tomllib

import numpy as np
import pytest

from devices.errors import FileFormatError, InvalidValueError
from devices.types import DeviceInfo, FrameBlock, SourceState
from feedback.device_config import parse_device_config
from feedback.pipeline import Pipeline
from feedback.types import Flag

PAD = """
[device]
id = "pad"
rows = 4
cols = 3
films = 1
pitch_mm = 2.0
sample_rate_hz = 100.0
volts_per_count = [1e-3]
[films]
force_mv_per_n = 100.0
[amplifier]
{amplifier}
"""
NEWTONS_PER_COUNT = 1e-3 / (100.0 * 1e-3)  # volts per count / (mV/N / 1000)


def pad(amplifier='coupling = "dc"'):
    return parse_device_config(tomllib.loads(PAD.format(amplifier=amplifier)), "pad.toml")


def block(device, counts, t0=0):
    n = len(counts)
    return FrameBlock(device.info, counts, np.arange(t0, t0 + n), (np.arange(t0, t0 + n) * 10_000).astype(np.uint64),
                      1000.0 + np.arange(t0, t0 + n) * 0.01)


def grasp(n=600, load=None):
    """Frames (n, 4, 3, 1): unloaded, then ``load`` counts per taxel from frame 100 to 400."""
    counts = np.zeros((n, 4, 3, 1), np.int16)
    if load is not None:
        counts[100:400, ..., 0] = load
    return counts


LOAD = np.array([[0, 0, 0], [0, 300, 100], [0, 500, 0], [0, 0, 0]], np.int16)


def test_a_dc_force_only_device_reads_static_forces_as_they_are():
    device = pad()
    assert device.force_only and device.dc_coupled and device.rigid_mv_per_n is None
    maps = Pipeline(device).process(block(device, grasp(load=LOAD)))
    held = [m for m in maps if 1.5 <= m.t_s <= 3.9]
    assert held
    want = LOAD * NEWTONS_PER_COUNT
    for m in held:  # a DC sensor holds a static load: no decay over 2.4 s, no drift
        np.testing.assert_allclose(m.total_force_n, want, atol=1e-9)
        assert m.grasp_force_n == pytest.approx(want.sum())
    m = held[-1]
    assert (np.asarray(m.flag) == Flag.FORCE_ONLY).all() and Flag.FORCE_ONLY.text.startswith("force only")
    for name in ("modulus_kpa", "modulus_lo_kpa", "modulus_hi_kpa", "force_ratio", "force_ratio_se",
                 "rigid_force_n", "quality_r2", "tooth_protrusion"):
        assert np.isnan(getattr(m, name)).all(), name
    assert (np.asarray(m.class_index) < 0).all() and m.thickness is None
    # contact, area, centre of pressure and peak, computed here from the loads
    contact = want >= Pipeline(device).settings.contact_on_n
    np.testing.assert_array_equal(m.contact, contact)
    assert m.contact_area_mm2 == pytest.approx(contact.sum() * 4.0)
    r, c = np.indices(want.shape)
    w = np.where(contact, want, 0)
    assert m.centre_of_pressure_mm == pytest.approx(((w * r).sum() / w.sum() * 2.0, (w * c).sum() / w.sum() * 2.0))
    assert m.peak == (pytest.approx(5.0), (2, 1))
    np.testing.assert_allclose(m.pressure_kpa, want / 4.0 * 1e3)
    after = [m for m in maps if m.t_s > 4.5]
    assert all(m.grasp_force_n == pytest.approx(0.0, abs=1e-9) and not np.asarray(m.contact).any() for m in after)


def test_a_force_only_device_raises_overforce_and_sensor_lost():
    device = pad()
    p = Pipeline(device)
    p.set_overforce_threshold(0.05)
    maps = p.process(block(device, grasp(load=LOAD)))
    edges = [(a.kind, a.state.value) for m in maps for a in m.edges]
    assert ("overforce", "raised") in edges and ("overforce", "cleared") in edges
    lost = p.set_source_state(SourceState.STALLED, maps[-1].t_s + 0.3, "no frames")
    assert not lost.live and any(a.kind == "sensor_lost" for a in lost.alerts)
    assert not any(a.kind.startswith("stiff") for m in maps for a in m.edges)  # no stiffness, no stiff spot


def test_a_charge_coupled_single_film_reconstructs_its_high_passed_force():
    """The paper's total-force film alone, through its charge amplifier: the force is rebuilt as for two films."""
    device = pad("tau_s = 2.0")
    assert not device.dc_coupled
    tau, rate = 2.0, 100.0
    force = np.zeros(600)
    force[100:400] = 3.0  # 300 counts a taxel: the counts' rounding, integrated, stays small
    # the film's high-passed output, as the amplifier makes it: y[n] = a (y[n-1] + x[n] - x[n-1])
    a = tau / (tau + 1 / rate)
    y = np.zeros_like(force)
    for n in range(1, len(force)):
        y[n] = a * (y[n - 1] + force[n] - force[n - 1])
    counts = np.rint(y / NEWTONS_PER_COUNT).astype(np.int16)[:, None, None, None] * np.ones((1, 4, 3, 1), np.int16)
    maps = Pipeline(device).process(block(device, counts))
    held = [m for m in maps if 1.5 <= m.t_s <= 3.9]
    forces = np.array([m.total_force_n.mean() for m in held])
    assert np.all(np.abs(forces - 3.0) < 0.06), forces  # within 2 % over the 2.4 s hold


def test_two_film_frames_do_not_run_on_a_force_only_device_file():
    device = pad()
    two = DeviceInfo(4, 3, 100.0, (1e-3, 1e-3), 2.0, "pad")
    frames = FrameBlock(two, np.zeros((10, 4, 3, 2), np.int16), np.arange(10), np.arange(10) * 10000,
                        np.arange(10) * 0.01)
    with pytest.raises(InvalidValueError, match="frames of 2 films per taxel do not match device file pad.toml"):
        Pipeline(device).process(frames)


@pytest.mark.parametrize("change, needle", [
    (("films = 1", "films = 3"), "key 'device.films' must be an integer in [1, 2]"),
    (("volts_per_count = [1e-3]", "volts_per_count = [1e-3, 1e-3]"), "must hold one number per film (1)"),
    (("force_mv_per_n = 100.0", "total_mv_per_n = 100.0"),
     "key 'films.total_mv_per_n' does not apply to a device with 1 film per taxel (it gives force_mv_per_n)"),
    (("force_mv_per_n = 100.0", ""), "key 'films.force_mv_per_n' is missing"),
    (('coupling = "dc"', 'coupling = "dc"\ntau_s = 2.0'), "key 'amplifier.tau_s' does not apply"),
    (('coupling = "dc"', ""), "key 'amplifier.tau_s' is missing"),
])
def test_a_bad_force_only_device_file_is_one_line(change, needle):
    text = PAD.format(amplifier='coupling = "dc"').replace(*change)
    with pytest.raises(FileFormatError) as exc:
        parse_device_config(tomllib.loads(text), "pad.toml")
    assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)
