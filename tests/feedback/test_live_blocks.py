"""Live-size blocks (issue 14): the per-call shortcuts give what the code they replaced gave.

The window feeds the pipeline about one hop (25 frames) per GUI tick, so each
``Pipeline.process`` makes one map and its fixed cost is what the window pays.
Shortcuts taken for that case are checked here against the implementations
they replaced (kept below), on random inputs, and the whole pipeline on random
streams cut at random block sizes (1 frame, 25 frames cut across hops, 0-60)
against 1000-frame blocks, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from devices.types import FrameBlock
from feedback import force_window
from feedback.adaptive_window import AdaptiveWindow, cumsum_rows
from feedback.map_readings import _last_row
from feedback.stream_clock import StreamClock
from tests.feedback.alert_regions_reference import _hysteresis, _quantile_sorted
from tests.feedback.test_signal_stage import DEV, _assert_identical, _counts, _maps


def _hysteresis_reference(on, keep, prev):
    """``stiff_spot._hysteresis`` before (issue 14): the running-maximum form for every k."""
    row = np.arange(-1, on.shape[0]).reshape(-1, *([1] * (on.ndim - 1)))
    on_at = np.maximum.accumulate(np.where(np.concatenate([prev[None], on]), row, -2), axis=0)
    dropped_at = np.maximum.accumulate(np.where(np.concatenate([np.zeros_like(prev[None]), ~keep]), row, -2),
                                       axis=0)
    return ((on_at > -2) & (dropped_at <= on_at))[1:]


@pytest.mark.parametrize("shape", [(16, 8), (1, 1), (32, 32)])
def test_hysteresis_hop_by_hop_for_few_hops_is_the_running_maximum_form(shape):
    rng = np.random.default_rng(7)
    for k in (1, 2, 3, 5, 40):
        for _ in range(20):
            on = rng.random((k, *shape)) < 0.2
            keep = rng.random((k, *shape)) < 0.7
            prev = rng.random(shape) < 0.3
            np.testing.assert_array_equal(_hysteresis(on, keep, prev), _hysteresis_reference(on, keep, prev))


def _clock_map_reference(clock: StreamClock, device_s, host_s, period_s):
    """``StreamClock.map`` before (issue 14): the backward steps found with ``np.diff(prepend=...)``."""
    device_s = np.asarray(device_s, dtype=np.float64)
    if device_s.size == 0:
        return device_s.copy()
    if clock._origin is None:
        clock._origin = float(device_s[0])
    t = device_s - clock._origin
    if not clock._seekable:
        previous = clock._last[0] if clock._last is not None else -np.inf
        back = np.flatnonzero(np.diff(device_s, prepend=previous) < 0)
        for j in back:
            before_t = t[j - 1] if j > 0 else clock._last[2]
            before_host = (host_s[j - 1] if j > 0 else clock._last[1]) if host_s is not None else None
            step = period_s if host_s is None else max(float(host_s[j] - before_host), period_s)
            shift = before_t + step - t[j]
            t[j:] += shift
            clock._origin -= shift
    host_last = float(host_s[-1]) if host_s is not None else float("nan")
    clock._last = (float(device_s[-1]), host_last, float(t[-1]))
    return t


@pytest.mark.parametrize("with_host", [True, False])
def test_stream_clock_finds_the_same_restarts_as_before(with_host):
    rng = np.random.default_rng(5)
    for trial in range(30):
        n = 400
        device = np.arange(n) * 1e-3 + 7.0
        for at in rng.integers(0, n, rng.integers(0, 4)):  # the device restarts its clock
            device[at:] -= rng.uniform(0.0, 9.0)
        device[rng.integers(0, n)] = np.nan if trial % 7 == 3 else device[0]
        host = np.arange(n) * 1e-3 + 100.0 + rng.uniform(0, 1e-4, n) if with_host else None
        new, ref = StreamClock(), StreamClock()
        a = 0
        while a < n:
            b = min(n, a + int(rng.integers(0, 30)))
            h = None if host is None else host[a:b]
            np.testing.assert_array_equal(new.map(device[a:b], h, 1e-3), _clock_map_reference(ref, device[a:b], h,
                                                                                              1e-3))
            assert new._last == ref._last or np.isnan(new._last[1]) and new._last[0] == ref._last[0]
            assert new._origin == ref._origin
            a = b


def _cuts(n, rng, sizes):
    cuts, a = [0], 0
    while a < n:
        a = min(n, a + int(rng.choice(sizes)))
        cuts.append(a)
    return cuts


@pytest.mark.parametrize("sizes", [(1,), (25,), (24, 25, 26, 1, 50), tuple(range(61))], ids=str)
def test_live_size_blocks_give_the_maps_of_1000_frame_blocks(sizes):
    counts = _counts(n=3000, seed=11)
    n = len(counts)
    t_us = (np.arange(n) * 1000 + 5_000_000).astype(np.uint64)
    block = FrameBlock(DEV.info, counts, np.arange(n, dtype=np.uint32), t_us, t_us * 1e-6 + 50.0)
    ref = _maps(block, list(range(0, n, 1000)) + [n])
    rng = np.random.default_rng(len(sizes))
    cuts = _cuts(n, rng, sizes)
    if sizes == (25,):
        cuts = [0, 13] + list(range(38, n, 25)) + [n]  # every block cuts a hop
    _assert_identical(_maps(block, cuts), ref)


def _quantile_sorted_reference(flat, n, q):
    """``stiff_spot._quantile_sorted`` before (issue 14): the array form for every number of rows."""
    pos = q * np.maximum(n - 1, 0)
    below = np.floor(pos).astype(int)
    rows = np.arange(flat.shape[0])
    lo = flat[rows, below]
    hi = flat[rows, np.ceil(pos).astype(int)]
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, lo + (pos - below) * (hi - lo), np.nan)


def test_quantiles_of_a_hop_or_two_row_by_row_are_the_array_forms():
    rng = np.random.default_rng(9)
    for k in (1, 2, 3, 7):
        for _ in range(200):
            t = int(rng.integers(1, 40))
            values = np.exp(rng.normal(3, 2, (k, t)))
            values[rng.random((k, t)) < 0.05] = 1.0  # ties
            usable = rng.random((k, t)) < rng.random()
            flat = np.where(usable, values, np.inf)
            flat.sort(axis=1)
            n = usable.sum(axis=1)
            for q in (0.25, 0.5, 0.9, 0.0, 1.0):
                np.testing.assert_array_equal(_quantile_sorted(flat, n, q), _quantile_sorted_reference(flat, n, q))


def _last_row_reference(mask):
    """``map_readings._last_row`` before (issue 14)."""
    k = mask.shape[0]
    rows = np.arange(1, k + 1, dtype=np.int16 if k < 32767 else np.int64).reshape(-1, *([1] * (mask.ndim - 1)))
    return (mask * rows).max(axis=0) if k else np.zeros(mask.shape[1:], dtype=rows.dtype)


def test_last_row_of_one_hop_is_the_general_form():
    rng = np.random.default_rng(4)
    for k in (0, 1, 2, 5):
        mask = rng.random((k, 16, 8)) < 0.5
        got, want = _last_row(mask), _last_row_reference(mask)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


class _CopyingWindow(AdaptiveWindow):
    """``AdaptiveWindow`` before (issue 14): the running sums copied into a new array at every push and
    rebased to the oldest row kept."""

    def reset(self) -> None:
        super().reset()
        self._run = np.zeros((1, 7, self.taxels))

    def push(self, hop_sums):
        k = hop_sums.shape[0]
        h0 = self._run.shape[0] - 1
        run = np.empty((h0 + 1 + k, 7, self.taxels))
        run[:h0 + 1] = self._run
        cumsum_rows(hop_sums, out=run[h0 + 1:], start=self._run[-1])
        out = np.empty((k, 7, self.taxels))
        ready = np.empty((k, self.taxels), dtype=bool)
        for a in range(0, self.taxels, 512):
            b = min(self.taxels, a + 512)
            self._push_taxels(run[:, :, a:b], h0, slice(a, b), out[:, :, a:b], ready[:, a:b])
        keep = run[-(self.window_hops + 1):]
        self._run = keep - keep[0]
        return out, ready


def _hop_sums_of_a_changing_ratio(hops, taxels, rng, hop=25):
    """Exact integer hop sums ``(hops, 7, taxels)`` of a 10 Hz vibration whose ratio steps at random hops."""
    n = hops * hop
    t = np.arange(n) / 1000.0
    x = np.rint(400 * np.sin(2 * np.pi * 10 * t)[:, None] + rng.normal(0, 2, (n, taxels)))
    ratio = np.full((n, taxels), 0.3)
    for taxel in range(taxels):
        for at in rng.integers(0, n, 3):
            ratio[at:, taxel] = rng.uniform(0.1, 0.9)
    y = np.rint(ratio * x + rng.normal(0, 2, (n, taxels)))
    x[rng.random(n) < 0.002] = 0.0  # a few dull frames
    shape3 = (hops, hop, taxels)
    weights = np.stack([np.ones(hop), np.arange(hop, dtype=float)])
    return force_window._hop_sums(x.reshape(shape3), y.reshape(shape3), x.reshape(shape3), y.reshape(shape3),
                                  None, weights)[:, :7]


@pytest.mark.parametrize("taxels", [3, 600])
def test_running_sums_kept_in_a_buffer_give_the_windows_of_the_copying_form(taxels):
    rng = np.random.default_rng(taxels)
    sums = _hop_sums_of_a_changing_ratio(400, taxels, rng)
    args = (20, 4, taxels, 5.0, 0.3, 1.0)
    new, ref = AdaptiveWindow(*args), _CopyingWindow(*args)
    a = 0
    while a < len(sums):
        b = min(len(sums), a + int(rng.choice([0, 1, 1, 1, 2, 7, 40, 100])))
        got, want = new.push(sums[a:b]), ref.push(sums[a:b])
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        if a > 200 and not getattr(new, "_was_reset", False):  # once, mid-stream: as after a loss of the source
            new.reset()
            ref.reset()
            new._was_reset = True
        a = b
    assert new.restarts == ref.restarts > 0


@pytest.mark.parametrize(("taxels", "hops"), [(1, 40), (37, 3), (512, 1)])
def test_taxels_taken_more_at_a_time_for_fewer_hops_give_the_same_maps(monkeypatch, taxels, hops):
    from feedback import adaptive_window

    counts = _counts(n=3000, seed=2)
    n = len(counts)
    block = FrameBlock(DEV.info, counts, np.arange(n, dtype=np.uint32), (np.arange(n) * 1000).astype(np.uint64),
                       np.arange(n) * 1e-3)
    ref = _maps(block, [0, n])
    monkeypatch.setattr(adaptive_window, "_TAXELS_AT_A_TIME", taxels)
    monkeypatch.setattr(adaptive_window, "_HOPS_AT_A_TIME", hops)
    monkeypatch.setattr(force_window, "_TAXELS_AT_A_TIME", taxels)
    _assert_identical(_maps(block, _cuts(n, np.random.default_rng(taxels), (1, 25, 26, 60, 300))), ref)


def test_a_64x64_jaw_in_live_blocks_gives_the_maps_of_1000_frame_blocks():
    from benchmarks.bench_scale import grasp_counts
    from benchmarks.shapes import device_of_shape
    from feedback.pipeline import Pipeline
    from tests.feedback.test_signal_stage import CLASSES, CURVE

    dev = device_of_shape(64, 64)
    counts = grasp_counts(dev, CURVE, 1.6)
    n = len(counts)
    t_us = (np.arange(n) * 1000).astype(np.uint64)
    block = FrameBlock(dev.info, counts, np.arange(n, dtype=np.uint32), t_us, t_us * 1e-6)

    def maps(cuts):
        p = Pipeline(dev, CURVE, CLASSES)
        return [m for a, b in zip(cuts[:-1], cuts[1:], strict=True) for m in p.process(block.slice(a, b))]

    ref = maps([0, 1000, n])
    assert any((m.flag == 0).any() for m in ref)
    _assert_identical(maps([0, 7, *range(32, n, 25), n]), ref)


@pytest.mark.parametrize("shape", [(2, 16, 8), (2, 64, 64), (300,)])
def test_running_max_and_sum_row_by_row_are_numpy_s_accumulations(shape):
    """The health checks' and held readings' running maxima and sums (adaptive_window.running_max, running_sum)
    against numpy's accumulations along the first axis, bit for bit: ints, bools and floats, short and long rows."""
    from feedback.adaptive_window import running_max, running_sum

    rng = np.random.default_rng(11)
    for k in (1, 2, 7, 40):
        ints = rng.integers(-5, 50, (k, *shape)).astype(np.int32)
        np.testing.assert_array_equal(running_max(ints), np.maximum.accumulate(ints, axis=0))
        flags = rng.random((k, *shape)) < 0.3
        np.testing.assert_array_equal(running_sum(flags), np.cumsum(flags, axis=0))
        floats = rng.normal(size=(k, *shape)) * np.exp(rng.normal(0, 8, (k, *shape)))
        np.testing.assert_array_equal(running_sum(floats), np.cumsum(floats, axis=0))
        assert running_sum(floats).dtype == np.float64

