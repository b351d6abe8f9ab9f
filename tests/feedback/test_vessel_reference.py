"""The vessel test against the plain reference it was before issue 14 made it faster.

The reference keeps each hop's forces and, at every test, divides by the grasp,
smooths with a cumulative sum and detrends the window it needs; the alert keeps
each hop's smoothed share instead and reads the window as one slice. On random
grasps (pulsing or not, partly off the tissue, with gaps and a jaw that opens)
cut into random blocks, every test gives the same answer to float rounding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from feedback.alerts.base import AlertContext, HopInputs
from feedback.alerts.vessel import _EIGHT, Pulse, Vessel, VesselSettings, _bases, _slice


def _moving_average(y, width):
    if width <= 1:
        return y
    c = np.cumsum(np.concatenate([np.zeros((1, y.shape[1])), y]), axis=0)
    return (c[width:] - c[:-width]) / width


class Reference(Vessel):
    """The vessel test as it was (ring of forces, the share and its moving average per test)."""

    def reset(self) -> None:
        super().reset()
        self._ring: tuple[np.ndarray, ...] | None = None  # force (C, T), contact (C, T), grasp (C,), t (C,)
        self._count = 0  # hops written since reset
        self._streak: list[Pulse] = []
        self._since_positive = 0
        self._last_reason = ""
        self._fresh = False  # a positive test not yet turned into a raise or a restatement
        self._shape: tuple[int, ...] = ()

    # ---- the ring of recent hops
    def _push(self, hops: HopInputs) -> None:
        k = len(hops)
        finite = np.isfinite(hops.total_force_n).reshape(k, -1)
        force = np.maximum(np.where(finite, hops.total_force_n.reshape(k, -1), 0.0), 0.0)
        contact = hops.contact.reshape(k, -1) & finite
        # every taxel's force counts towards the grasp, in contact or not: under a held force,
        # a band that takes more with each beat takes it from the taxels around it
        grasp = force.sum(axis=1)
        if self._ring is None or self._shape != hops.contact.shape[1:]:
            self._shape = hops.contact.shape[1:]
            c, t = self._capacity, force.shape[1]
            self._ring = (np.zeros((c, t)), np.zeros((c, t), dtype=bool), np.zeros(c), np.full(c, np.nan))
            self._count = 0
        ring_force, ring_contact, ring_grasp, ring_t = self._ring
        if k > self._capacity:
            force, contact, grasp = force[-self._capacity:], contact[-self._capacity:], grasp[-self._capacity:]
            times = hops.t_s[-self._capacity:]
            self._count += k - self._capacity
        else:
            times = hops.t_s
        at = (self._count + np.arange(len(times))) % self._capacity
        ring_force[at], ring_contact[at], ring_grasp[at], ring_t[at] = force, contact, grasp, times
        self._count += len(times)

    def _recent(self, n: int) -> tuple[np.ndarray, ...]:
        """The newest ``n`` hops of the ring, oldest first."""
        at = (self._count - n + np.arange(n)) % self._capacity
        return tuple(a[at] for a in self._ring)


    def _test(self) -> Pulse | None:
        st = self.settings
        rows, cols = self._shape
        n_all = min(self._count, self._capacity)
        if n_all < self._min_hops:
            self._last_reason = "no steady grasp to feel a pulse"
            return None
        force, contact, grasp, times = self._recent(n_all)
        now = grasp[-1]
        if not now >= st.min_grasp_n:
            self._last_reason = "no steady grasp to feel a pulse (jaw open)"
            return None
        steady = (grasp >= st.steady_fraction * now) & (grasp <= now / st.steady_fraction)
        steady[:-1] &= ~(np.diff(times) > 1.5 * self.context.hop_s)  # a gap breaks the span
        breaks = np.flatnonzero(~steady)
        first = int(breaks[-1]) + 1 if breaks.size else 0
        if first > 0 or self._count <= self._capacity:  # the grasp steadied (or the stream began) in view
            span = n_all - first - self._settle
        else:
            span = n_all
        n = min(span, self._capacity - self._settle)
        n -= n % self._every  # a few window lengths only, so their bases are cached
        if n < self._min_hops:
            self._last_reason = "no steady grasp to feel a pulse (jaw closing, opening or moving)"
            return None
        force, contact, grasp = force[-n:], contact[-n:], grasp[-n:]
        held = contact.all(axis=0)  # a band must be in contact throughout
        if held.sum() < self._min_taxels:
            self._last_reason = "too few taxels in contact to feel a pulse"
            return None
        carried = force.any(axis=0)  # taxels off the tissue carry nothing and tell nothing
        share = force[:, carried] / grasp[:, None]  # every taxel's share: the rest of the jaw gives what a band takes
        smooth = _moving_average(share, self._smooth)
        smooth = smooth[(smooth.shape[0] - 1) % self._step::self._step]  # the newest value kept
        m = smooth.shape[0]
        dt = self._step * self.context.hop_s
        trend, bases, admissible = _bases(m, dt, tuple(self._rates.tolist()), st.min_cycles)
        if not admissible.any():
            return None
        y = smooth - trend @ (trend.T @ smooth)
        variance = np.einsum("nt,nt->t", y, y)
        coef = (bases @ y).reshape(len(self._rates), 2, -1)  # (rates, cos/sin, taxels)
        power = np.einsum("fkt,fkt->ft", coef, coef)
        total = variance.sum()
        if not total > 0:
            return None
        pooled = np.where(admissible, power.sum(axis=1) / total, 0.0)
        f = int(np.argmax(pooled))
        self._last_reason = "no pulse under the jaw"
        if pooled[f] < st.min_explained:
            return None
        rate_hz = float(self._rates[f])
        if 0 < f < len(pooled) - 1 and admissible[f - 1] and admissible[f + 1]:  # between grid rates
            a, b, c = pooled[f - 1:f + 2]
            if a - 2 * b + c < 0:
                rate_hz += 0.5 * (a - c) / (a - 2 * b + c) * st.rate_step_hz
        held = held[carried]
        with np.errstate(invalid="ignore", divide="ignore"):
            explained = np.where(variance > 0, power[f] / variance, 0.0)
        z = coef[f, 0] + 1j * coef[f, 1]
        amp = np.abs(z)
        strong = (explained >= st.min_explained) & held
        if not strong.any():
            return None
        s = int(np.argmax(np.where(strong, amp, -1.0)))
        in_phase = np.real(z * np.conj(z[s])) >= math.cos(math.radians(st.max_phase_deg)) * amp * amp[s]
        member = strong & in_phase & (amp >= st.min_relative_amplitude * amp[s])
        grid = np.zeros(rows * cols, dtype=bool)
        where = np.flatnonzero(carried)
        grid[where[member]] = True
        labels, _ = ndimage.label(grid.reshape(rows, cols), structure=_EIGHT)
        band = labels == labels.flat[where[s]]
        if band.sum() < self._min_taxels:
            return None
        # the strongest taxel's pulse amplitude in newtons: share amplitude times the mean grasp
        amplitude_n = float(amp[s] * math.sqrt(2.0 / m) * grasp.mean())
        if amplitude_n < st.min_pulse_n:
            return None
        return Pulse(rate_hz, band, amplitude_n)



def _inputs(k, shape, rng, hop_s):
    t = np.arange(1, k + 1) * hop_s
    share = np.ones(shape)
    r0 = rng.integers(0, shape[0] - 3)
    share[r0:r0 + 3] = rng.uniform(2, 8)
    rate = rng.uniform(0.8, 2.5)
    wave = rng.uniform(0.04, 0.1) * np.sin(2 * np.pi * rate * t + rng.uniform(0, 6))
    s = np.broadcast_to(share, (k, *shape)).copy()
    s[:, r0:r0 + 3] *= (1 + wave)[:, None, None]
    jaw = rng.uniform(2, 8) * (1 + 0.25 * np.sin(2 * np.pi * 10.0 * t))
    open_at = rng.integers(k // 3, k)
    jaw[open_at:open_at + rng.integers(0, 80)] = 0.0  # the jaw lets go for a while
    force = s / s.sum(axis=(1, 2), keepdims=True) * jaw[:, None, None]
    force += rng.normal(0.0, 1e-4, force.shape)
    contact = force > 1e-3
    off = rng.random(shape) < 0.2  # taxels off the tissue: no force, no contact
    off[r0:r0 + 3] = False
    force[:, off] = 0.0
    contact[:, off] = False
    force[rng.random(force.shape) < 1e-3] = np.nan  # an invalid taxel now and then
    if rng.random() < 0.5:
        t = t.copy()
        t[k // 2:] += 0.2  # a gap in the stream
    z = np.zeros((k, *shape))
    return HopInputs(t, t + 100.0, np.nansum(force, axis=(1, 2)), force, contact, z, z,
                     np.zeros((k, *shape), np.int8), np.zeros((k, *shape), np.int8))


@pytest.mark.parametrize("seed", range(6))
def test_the_vessel_test_is_the_references_on_random_grasps_cut_at_random(seed):
    rng = np.random.default_rng(seed)
    shape = [(16, 8), (8, 4), (32, 32)][seed % 3]
    hop_s = [0.025, 0.05][seed % 2]
    ctx = AlertContext(hop_s=hop_s, pitch_mm=1.0)
    settings = VesselSettings(min_explained=0.3, min_pulse_n=1e-4)
    fast, ref = Vessel(settings, ctx), Reference(settings, ctx)
    got, want = [], []
    fast._test = _recording(fast._test, got)
    ref._test = _recording(ref._test, want)
    k = int(rng.integers(300, 600))
    hops = _inputs(k, shape, rng, hop_s)
    a = 0
    while a < k:
        b = min(k, a + int(rng.integers(1, 260)))  # beyond the ring's capacity at times
        fast.update(_slice(hops, a, b))
        ref.update(_slice(hops, a, b))
        a = b
    assert len(got) == len(want) > 10
    pulses = 0
    for g, w in zip(got, want, strict=True):
        assert g[1] == w[1]  # the reason
        assert (g[0] is None) == (w[0] is None)
        if g[0] is not None:
            pulses += 1
            assert g[0].rate_hz == pytest.approx(w[0].rate_hz, rel=1e-9)
            assert g[0].amplitude_n == pytest.approx(w[0].amplitude_n, rel=1e-9)
            assert np.array_equal(g[0].band, w[0].band)
    assert 0 < pulses < len(got)


def _recording(test, into):
    def run():
        out = test()
        into.append((out, test.__self__._last_reason))
        return out
    return run
