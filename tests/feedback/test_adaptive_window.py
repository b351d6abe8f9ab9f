"""The adaptive regression window: fast after a change, the fixed window's readings while nothing changes."""

import numpy as np
import pytest

from feedback.calibration import load_calibration
from feedback.classes import load_classes
from feedback.device_config import load_device_config
from feedback.pipeline import Pipeline, PipelineSettings
from tests.feedback.synth import as_block, film_counts, vibration_force_n

DEV = load_device_config()
CURVE = load_calibration()
CLASSES = load_classes()
RATE = DEV.sample_rate_hz
STEP_FRAME = 3000
# a fourfold stiffening where the shipped curve is steep (its ratio rises 0.30 -> 0.61)
E_BEFORE, E_AFTER = 5.0, 20.0


def _step_counts(e_before=E_BEFORE, e_after=E_AFTER, noise=2.0, seed=0, n=6000):
    """A held vibrating grasp whose tissue stiffens under every taxel at STEP_FRAME."""
    total = vibration_force_n(n, RATE, 0.2, 0.05)
    ratio = np.where(np.arange(n)[:, None, None] < STEP_FRAME, float(CURVE.force_ratio(e_before)),
                     float(CURVE.force_ratio(e_after)))
    return film_counts(DEV, ratio, np.broadcast_to(total[:, None, None], (n, DEV.rows, DEV.cols)), noise, seed)


def _maps(counts, settings, block=25):
    p = Pipeline(DEV, CURVE, CLASSES, settings)
    b = as_block(DEV, counts)
    maps = []
    for a in range(0, len(b), block):
        maps += p.process(b.slice(a, a + block))
    return p, maps


def _hops_to_settle(maps, e_after):
    """Hops after the step until the median reading stays within 10 % of the step of its final value."""
    t_step = STEP_FRAME / RATE
    post = [m for m in maps if m.t_s >= t_step]
    final = np.nanmedian(post[-1].modulus_kpa)
    band = 0.1 * abs(e_after - E_BEFORE)
    inside = [bool(np.isfinite(m.modulus_kpa).any()) and abs(np.nanmedian(m.modulus_kpa) - final) <= band
              for m in post]
    return len(inside) - int(np.argmin(inside[::-1])) if not all(inside) else 0


def test_a_step_is_read_within_the_minimum_window_not_the_whole():
    _, fixed = _maps(_step_counts(), PipelineSettings(change_z=0.0))
    p, adaptive = _maps(_step_counts(), PipelineSettings())
    hop_s = p.hop_frames / RATE
    # the fixed window needs most of its 20 hops; the adaptive one its minimum (4 hops) and a hop
    assert _hops_to_settle(fixed, E_AFTER) >= 16
    assert _hops_to_settle(adaptive, E_AFTER) * hop_s <= PipelineSettings().min_window_s + 2 * hop_s
    assert p._window._windows.restarts >= DEV.rows * DEV.cols  # every taxel restarted, at least once
    # after the change the reading is the new tissue's, with the same noise as the fixed window's
    late = lambda maps: np.array([m.modulus_kpa for m in maps if m.t_s > 5.0])  # noqa: E731
    a, f = late(adaptive), late(fixed)
    assert np.nanmedian(a) == pytest.approx(E_AFTER, rel=0.05)
    np.testing.assert_allclose(np.nanstd(a, axis=0), np.nanstd(f, axis=0), rtol=0.02)


def test_while_nothing_changes_the_readings_are_the_fixed_windows_bit_for_bit():
    total = vibration_force_n(6000, RATE, 0.2, 0.05)
    e = np.full((DEV.rows, DEV.cols), 20.0)
    e[5:9, 3:6] = 250.0  # an inclusion that stays where it is
    counts = film_counts(DEV, CURVE.force_ratio(e), total, noise_counts=3.0, seed=4)
    p, adaptive = _maps(counts, PipelineSettings())
    _, fixed = _maps(counts, PipelineSettings(change_z=0.0))
    assert p._window._windows.restarts == 0
    for a, f in zip(adaptive, fixed, strict=True):
        np.testing.assert_array_equal(a.force_ratio, f.force_ratio)
        np.testing.assert_array_equal(a.force_ratio_se, f.force_ratio_se)


def test_a_pulsing_ratio_does_not_restart_the_window():
    """A vessel's pulse modulates the ratio by several % at ~1 Hz: below change_rel, averaged in."""
    n = 8000
    t = np.arange(n) / RATE
    total = np.broadcast_to(vibration_force_n(n, RATE, 0.2, 0.05)[:, None, None], (n, DEV.rows, DEV.cols))
    ratio = float(CURVE.force_ratio(30.0)) * (1.0 + 0.08 * np.sin(2 * np.pi * 1.2 * t))[:, None, None]
    b = as_block(DEV, film_counts(DEV, ratio, total, 2.0, 3))
    p = Pipeline(DEV, CURVE, CLASSES, PipelineSettings())
    p.process(b.slice(0, 1000))  # the grasp's ramp may restart a window once: a change indeed
    windows = p._window._windows
    at_start = windows.restarts
    maps = p.process(b.slice(1000, n))
    assert windows.restarts == at_start
    assert np.isfinite(maps[-1].modulus_kpa).all()


def test_a_small_step_is_no_slower_than_with_the_fixed_window():
    _, fixed = _maps(_step_counts(20.0, 25.0), PipelineSettings(change_z=0.0))
    _, adaptive = _maps(_step_counts(20.0, 25.0), PipelineSettings())
    assert _hops_to_settle(adaptive, 25.0) <= _hops_to_settle(fixed, 25.0)
    late = lambda maps: np.array([m.modulus_kpa for m in maps if m.t_s > 5.0])  # noqa: E731
    np.testing.assert_allclose(np.nanstd(late(adaptive), axis=0), np.nanstd(late(fixed), axis=0), rtol=0.02)


@pytest.mark.parametrize("cut", [1, 7, 1000])
def test_the_restarts_do_not_depend_on_chopping(cut):
    counts = _step_counts(noise=3.0, seed=9)
    p_ref, ref = _maps(counts, PipelineSettings(), block=25)
    p, maps = _maps(counts, PipelineSettings(), block=cut)
    assert p.hop_frames == p_ref.hop_frames and len(maps) == len(ref)
    assert p._window._windows.restarts == p_ref._window._windows.restarts > 0
    for a, b in zip(maps, ref, strict=True):
        np.testing.assert_array_equal(a.force_ratio, b.force_ratio)
        np.testing.assert_array_equal(a.flag, b.flag)


def test_a_restarted_window_reports_its_larger_error_honestly():
    _, maps = _maps(_step_counts(), PipelineSettings())
    t_step = STEP_FRAME / RATE
    # the first fresh readings of the restarted windows (until then each taxel holds its last reading)
    short = next(m for m in maps if m.t_s > t_step and (np.isfinite(m.force_ratio_se) & ~m.held).any())
    fresh = np.isfinite(short.modulus_kpa) & ~short.held
    settled = [m for m in maps if m.t_s > 5.0][-1]
    # four hops hold a fifth of the full window: the slope's error is larger (at most sqrt(5) for white
    # noise; 1.38-1.51 measured for steps between 3 and 80 kPa on the shipped curve)
    ratio = np.nanmedian(np.asarray(short.force_ratio_se)[fresh]) / np.nanmedian(settled.force_ratio_se)
    assert 1.25 < ratio < 4.0
    assert (np.asarray(short.modulus_hi_kpa) - np.asarray(short.modulus_lo_kpa) >=
            np.asarray(settled.modulus_hi_kpa) - np.asarray(settled.modulus_lo_kpa))[fresh].mean() > 0.9


def test_settings_are_checked():
    with pytest.raises(ValueError, match="change_z"):
        PipelineSettings(change_z=-1.0)
    with pytest.raises(ValueError, match="min_window_s"):
        PipelineSettings(min_window_s=0.6)
