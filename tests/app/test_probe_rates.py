"""``palpate probe``'s two frame rates: by the device's clock and by arrival (``FrameRates``)."""

from __future__ import annotations

import numpy as np
import pytest

from app.commands.probe import FrameRates


def _rates(device_us, host_s, cuts=()):
    r = FrameRates()
    edges = [0, *cuts, len(device_us)]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        r.add(np.asarray(device_us[a:b], dtype=np.uint64), np.asarray(host_s[a:b], dtype=float))
    return r


def test_a_stream_that_arrives_late_and_catches_up_is_still_its_device_rate():
    # 2000 frames at 1 kHz by the device; the first 300 reach the host together, 0.3 s late
    device_us = np.arange(2000) * 1000
    host_s = np.maximum(device_us * 1e-6, 0.3)
    r = _rates(device_us, host_s, cuts=(1, 300, 301, 1234))
    assert r.frames == 2000
    assert r.device_hz == pytest.approx(1000.0, rel=1e-12)
    assert r.arrival_hz == pytest.approx(1999 / 1.699)  # faster than the device: no measure of it


def test_a_reconnect_starts_the_device_clock_again_and_the_time_unplugged_is_not_counted():
    first, second = np.arange(1000) * 2000, np.arange(500) * 2000  # 500 Hz, then again from 0
    device_us = np.concatenate([first, second])
    host_s = np.concatenate([first * 1e-6, 5.0 + second * 1e-6])  # 3 s unplugged between
    for cuts in ((), (1000,), (999, 1001), (10, 20, 1499)):
        r = _rates(device_us, host_s, cuts)
        assert r.device_hz == pytest.approx(500.0, rel=1e-12), cuts
        assert r.arrival_hz == pytest.approx(1499 / (5.0 + 0.998))


def test_frames_lost_on_the_link_show_as_a_lower_device_rate():
    device_us = np.arange(0, 4_000_000, 1000)[::4]  # every fourth frame of a 1 kHz device arrives
    r = _rates(device_us, device_us * 1e-6, cuts=(7, 500))
    assert r.device_hz == pytest.approx(250.0, rel=1e-12)


def test_no_rate_before_two_frames_of_a_stream():
    assert FrameRates().device_hz == 0.0 and FrameRates().arrival_hz == 0.0
    assert _rates([5000], [1.0]).device_hz == 0.0
    assert _rates([5000, 0], [1.0, 2.0]).device_hz == 0.0  # two streams of one frame each
