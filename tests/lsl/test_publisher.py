"""``LslPublisher`` stamps without a network: a block's frames keep the device's spacing."""

from __future__ import annotations

import numpy as np

from app.lsl_publish import LslPublisher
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
        # a device clock that went backwards (a restart): the host times as they are
        host = np.linspace(100.0, 100.007, 8)
        t = pub.frame_times(_block([5000, 6000, 7000, 0, 1000, 2000, 3000, 4000], host))
        np.testing.assert_allclose(t, pub.lsl_time(host))
    finally:
        pub.close()
