"""``LslPublisher``'s time stamps without a network: the device's spacing, never backwards."""

from __future__ import annotations

import numpy as np

from app.lsl_publish import FrameClock, LslPublisher
from devices.types import DeviceInfo, FrameBlock

INFO = DeviceInfo(2, 2, 1000.0, (1e-6, 1e-5), 1.0, "unit")


def _block(device_us, host_s):
    n = len(device_us)
    return FrameBlock(INFO, np.zeros((n, 2, 2, 2), np.int16), np.arange(n, dtype=np.uint32),
                      np.asarray(device_us, np.uint64), np.asarray(host_s, np.float64))


def test_a_block_sharing_one_arrival_is_back_dated_by_the_device_clock():
    pub = LslPublisher(source_label="unit-test")
    try:
        # 8 frames read at once at host time 100 s, one of them missing (a gap of 2 ms)
        dev = [0, 1000, 2000, 3000, 5000, 6000, 7000, 8000]
        t = pub.frame_times(_block(dev, [100.0] * 8))
        np.testing.assert_allclose(np.diff(t), np.diff(dev) * 1e-6, atol=1e-9)
        assert t[-1] == pub.lsl_time(100.0)
    finally:
        pub.close()


def test_stamps_of_jittered_blocks_never_go_back_and_keep_the_device_spacing():
    """A simulator's 10 ms blocks handed over 0-6 ms late (a busy machine): stepping each block's
    stamps back from its arrival went backwards; these never do, and are never after an arrival."""
    rng = np.random.default_rng(3)
    clock = FrameClock()
    stamps, arrivals = [], []
    for k in range(3000):  # 30 s
        dev_us = (k * 10 + np.arange(10)) * 1000
        arrival = 50.0 + (k + 1) * 0.010 + rng.uniform(0.0, 0.006) * (rng.random() < 0.3)
        stamps.append(clock.stamps(dev_us, np.full(10, arrival)))
        arrivals.append(np.full(10, arrival))
    t, a = np.concatenate(stamps), np.concatenate(arrivals)
    assert np.all(np.diff(t) > 0)
    assert np.all(t <= a + 1e-5)
    # the device's 1 kHz, not the blocks' steps, once the least delay is known (a few blocks)
    np.testing.assert_allclose(np.diff(t[1000:]), 1e-3, atol=1e-6)
    # the old stamping (each block back-dated from its own arrival) went back here
    dev_us = [(k * 10 + np.arange(10)) * 1000 for k in range(3000)]
    old = np.concatenate([arr - (dev[-1] - dev) * 1e-6 for arr, dev in zip(arrivals, dev_us, strict=True)])
    assert np.any(np.diff(old) < 0)


def test_a_device_clock_that_restarts_starts_a_new_timeline_still_forward():
    clock = FrameClock()
    first = clock.stamps(np.arange(100) * 1000, np.full(100, 10.1))
    # the device restarted (its clock at 0 again) 0.5 s later
    again = clock.stamps(np.arange(50) * 1000, np.full(50, 10.65))
    assert again[0] > first[-1] and np.all(np.diff(again) > 0)
    np.testing.assert_allclose(again[-1], 10.65, atol=1e-9)
    np.testing.assert_allclose(np.diff(again), 1e-3, atol=1e-9)


def test_a_drifting_device_clock_stays_within_a_millisecond_of_its_arrivals():
    """A device clock 100 ppm slow: the offset follows it (the least delay of the last 5 s)."""
    clock = FrameClock()
    worst = 0.0
    for k in range(36_000):  # an hour of 0.1 s blocks, device time drifting behind host time
        dev_us = np.round((k * 100 + np.arange(100)) * 1000 * (1 - 100e-6))
        arrival = 1000.0 + (k + 1) * 0.1
        t = clock.stamps(dev_us, np.full(100, arrival))
        worst = max(worst, arrival - t[-1])
    assert worst < 0.6e-3, worst
