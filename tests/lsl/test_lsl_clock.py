"""``LslSource``'s ``lsl_time_s`` over hours with a sender whose clock drifts against ours.

An inlet stands in for liblsl's, in simulated time: three hours of a 50 Hz stream whose sender
clock runs 50 ppm fast (a plain crystal's), its ``time_correction()`` giving the true offset at
the moment it is asked, as liblsl's background estimate would (to its own ~0.2 ms). Taken once per
connection, as before, the offset was 0.54 s wrong by the end; taken again every 2 s of stream it
stays within 1 ms (50 ppm x 2 s = 0.1 ms).
"""

from __future__ import annotations

import numpy as np
import pytest
from pylsl.util import LostError, TimeoutError

import devices.lsl_source as lsl_source
from devices.lsl_source import LslSource
from devices.types import DeviceInfo

INFO = DeviceInfo(2, 2, 50.0, (1e-6, 1e-5), 1.0, "drifting")
HOURS = 3.0
PPM = 50e-6
SENDER_START_S = 12_345.0  # the sender's clock reads this when ours reads 0


class DriftingInlet:
    """``pull_chunk`` hands over as many samples as it is asked for at once; time is simulated."""

    def __init__(self) -> None:
        self.next_frame = 0
        self.end_frame = int(HOURS * 3600 * INFO.sample_rate_hz)
        self.now_s = 0.0  # our clock: when the newest chunk was handed over
        self.true_times: list[np.ndarray] = []

    @staticmethod
    def sender(t_s):
        return SENDER_START_S + np.asarray(t_s) * (1 + PPM)

    def time_correction(self, timeout=None):  # noqa: ARG002 - pylsl's signature
        return float(self.now_s - self.sender(self.now_s))

    def pull_chunk(self, timeout, max_samples, dest_obj, min_samples, as_numpy):  # noqa: ARG002
        if self.next_frame >= self.end_frame:
            raise LostError("the simulated stream ends")
        k = self.next_frame + np.arange(max_samples)
        t = k / INFO.sample_rate_hz  # captured now (our clock)
        self.now_s = float(t[-1])
        self.next_frame += max_samples
        dest_obj[:max_samples] = 0
        self.true_times.append(t)
        return None, self.sender(t).tolist()


def stream_hours(monkeypatch, refresh_s: float) -> tuple[np.ndarray, np.ndarray, LslSource]:
    monkeypatch.setattr(lsl_source, "TIME_CORRECTION_REFRESH_S", refresh_s)
    src = LslSource("drifting", max_queued_frames=1 << 20)
    src._lost, src._timeout = LostError, TimeoutError  # what _run sets before it streams
    inlet = DriftingInlet()
    src._clock_offset_s = inlet.time_correction()  # what _connect takes when it connects
    src.time_corrections = 1
    src._stream(inlet, INFO)
    lsl_times = []
    while (block := src.read(0.0)) is not None:
        lsl_times.append(block.lsl_time_s)
    return np.concatenate(lsl_times), np.concatenate(inlet.true_times), src


def test_the_offset_is_refreshed_and_stays_within_a_millisecond(monkeypatch):
    got, true, src = stream_hours(monkeypatch, lsl_source.TIME_CORRECTION_REFRESH_S)
    assert len(got) == len(true) >= int(HOURS * 3600 * INFO.sample_rate_hz)
    error = np.abs(got - true)
    assert error.max() < 1e-3, error.max()
    assert src.time_corrections >= HOURS * 3600 / 2.5  # at the first chunk 2 s after the last one


def test_measured_once_it_drifts_away(monkeypatch):
    """What would have caught a source that never refreshes: the same stream, offset taken once."""
    got, true, _src = stream_hours(monkeypatch, float("inf"))
    assert np.abs(got - true).max() == pytest.approx(HOURS * 3600 * PPM, rel=0.01)  # 0.54 s
