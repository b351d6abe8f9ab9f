"""Vessel: a pulse under the jaw, a periodic force at 0.7-3 Hz (42-180 beats a minute) over a band of taxels.

A pressurised vessel pushes on the taxels over it with every beat, so the share
of the grasp that those taxels carry rises and falls at the heart rate, while
a stiff band that does not pulse carries a steady share however it is held.
The test, every ``eval_every_s`` while the grasp is steady:

1. the steady span: the newest hops in a row (no gap) whose grasp force (the
   sum of the contacted taxels' quasi-static forces) lies within
   ``steady_fraction`` .. 1/``steady_fraction`` of the newest, less the first
   ``settle_s``, at most ``max_window_s``; shorter than ``min_window_s``, no test;
2. per taxel in contact throughout, its share of the grasp force (this takes
   out whatever the whole jaw does: squeeze, hand motion, a pulse of the whole
   organ), smoothed by a ``lowpass_s`` moving average (100 ms has a zero at the
   paper's 10 Hz vibration and its harmonics, and damps hand tremor at 8-12 Hz);
3. least squares of a quadratic trend plus one sinusoid, for each rate on a
   grid from ``min_rate_hz`` to ``max_rate_hz`` with at least ``min_cycles``
   periods in the span: the rate whose sinusoid explains most of the detrended
   variance over all taxels is the candidate;
4. a pulse needs that pooled fraction and, in a band of at least
   ``min_area_mm2``, taxels each explained to ``min_explained``, in phase
   (within ``max_phase_deg``) with the strongest, at least ``min_relative_amplitude``
   of its amplitude and connected to it; the strongest must pulse by at least
   ``min_pulse_n``.

The alert raises after ``confirm`` positive tests in a row with rates within
``rate_tolerance`` of each other (about two to three beats after the grasp
steadies at 72 beats a minute), and clears ``off_s`` after the last positive one.
docs/pipeline.md has the basis of each number.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from devices.errors import InvalidValueError
from feedback.alerts.base import (
    AlertKind,
    CuePolicy,
    HopInputs,
    HopResult,
    Note,
    Sound,
    check_positive,
    describe_taxels,
    register,
    taxel_tuple,
)

_EIGHT = np.ones((3, 3), dtype=bool)
ANALYSIS_STEP_S = 0.05  # the test's sampling interval, after the moving average


@dataclass(frozen=True)
class VesselSettings:
    """Rates in Hz, durations in s; see the module docstring for what each does."""

    min_rate_hz: float = 0.7
    max_rate_hz: float = 3.0
    rate_step_hz: float = 0.1
    min_window_s: float = 1.0
    max_window_s: float = 4.0
    min_cycles: float = 1.5
    settle_s: float = 0.25
    steady_fraction: float = 0.6
    lowpass_s: float = 0.1
    eval_every_s: float = 0.25
    min_explained: float = 0.5
    max_phase_deg: float = 60.0
    min_relative_amplitude: float = 0.3
    min_pulse_n: float = 0.001
    min_area_mm2: float = 2.0
    min_grasp_n: float = 0.1
    confirm: int = 2
    rate_tolerance: float = 0.15
    off_s: float = 1.0

    def __post_init__(self) -> None:
        check_positive("vessel", **{k: v for k, v in self.__dict__.items() if k != "confirm"})
        if not self.min_rate_hz < self.max_rate_hz:
            raise InvalidValueError("vessel settings need min_rate_hz < max_rate_hz")
        if not self.min_window_s <= self.max_window_s:
            raise InvalidValueError("vessel settings need min_window_s <= max_window_s")
        for name in ("steady_fraction", "min_explained", "min_relative_amplitude"):
            if getattr(self, name) >= 1:
                raise InvalidValueError(f"vessel setting {name} must be below 1, got {getattr(self, name):g}")
        if not (isinstance(self.confirm, int) and not isinstance(self.confirm, bool) and self.confirm >= 1):
            raise InvalidValueError(f"vessel setting confirm must be an integer >= 1, got {self.confirm!r}")


@dataclass(frozen=True)
class Pulse:
    """One positive test: the rate, the band and how strongly its strongest taxel pulses."""

    rate_hz: float
    band: np.ndarray  # (rows, cols) bool
    amplitude_n: float


@register
class Vessel(AlertKind):
    name = "vessel"
    title = "vessel"
    value_unit = "/min"
    Settings = VesselSettings
    cue = CuePolicy(Sound("vessel", (Note(1100.0, 0.0, 0.07), Note(1100.0, 0.15, 0.07),
                                     Note(1100.0, 0.60, 0.07), Note(1100.0, 0.75, 0.07))),
                    priority=1, repeat_s=3.0)

    def _configure(self) -> None:
        st, ctx = self.settings, self.context
        self._every = ctx.hops(st.eval_every_s)
        self._capacity = max(ctx.hops(st.max_window_s + st.settle_s), self._every)
        self._min_hops = ctx.hops(st.min_window_s)
        self._settle = ctx.hops(st.settle_s) if st.settle_s > 0 else 0
        self._smooth = max(1, round(st.lowpass_s / ctx.hop_s))
        # then every other smoothed value (about 20 a second): the band ends at 3 Hz, and what the
        # moving average leaves above 10 Hz (under 0.1 of it) folds back only above 8 Hz
        self._step = max(1, round(ANALYSIS_STEP_S / ctx.hop_s))
        self._off_hops = ctx.hops(st.off_s)
        self._min_taxels = ctx.taxels_for_area(st.min_area_mm2, at_least=2)
        self._rates = np.arange(st.min_rate_hz, st.max_rate_hz + 1e-9, st.rate_step_hz)
        self._ring = None  # the window may have changed: start the ring afresh

    def reset(self) -> None:
        super().reset()
        # the ring of recent hops, a buffer read as one slice: (share, smoothed share, contact), each
        # (L, T), and grasp, t (L,); rows [0, _pos), the newest last
        self._ring: tuple[np.ndarray, ...] | None = None
        self._pos = 0
        self._count = 0  # hops written since reset
        self._streak: list[Pulse] = []
        self._since_positive = 0
        self._last_reason = ""
        self._fresh = False  # a positive test not yet turned into a raise or a restatement
        self._shape: tuple[int, ...] = ()
        self._y: np.ndarray | None = None  # the test's detrended signal (buffer)

    # ---- the ring of recent hops
    def _push(self, hops: HopInputs) -> None:
        k = hops.n
        finite = np.isfinite(hops.total_force_n).reshape(k, -1)
        force = np.maximum(np.where(finite, hops.total_force_n.reshape(k, -1), 0.0), 0.0)
        contact = hops.contact.reshape(k, -1) & finite
        # every taxel's force counts towards the grasp, in contact or not: under a held force,
        # a band that takes more with each beat takes it from the taxels around it
        grasp = np.add.reduce(force, axis=1)  # force.sum(axis=1), one call
        # every taxel's share of it: the rest of the jaw gives what a band takes (hops without a grasp
        # are never in a test's span: it needs one)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.divide(force, grasp[:, None], out=force)
        w = self._smooth
        keep = self._capacity + w - 1  # rows a test or the next smoothing can reach
        if self._ring is None or self._shape != hops.contact.shape[1:]:
            self._shape = hops.contact.shape[1:]
            t = share.shape[1]
            rows = 2 * keep
            self._ring = (np.zeros((rows, t)), np.zeros((rows, t)), np.zeros((rows, t), dtype=bool),
                          np.zeros(rows), np.full(rows, np.nan))
            self._pos = w - 1  # a share of zero before the first hop (never smoothed into a test)
            self._count = 0
        ring_share, ring_smooth, ring_contact, ring_grasp, ring_t = self._ring
        times = hops.t_s
        if k > keep:
            share, contact, grasp, times = share[-keep:], contact[-keep:], grasp[-keep:], times[-keep:]
            self._count += k - keep
            k = keep
        if self._pos + k > ring_share.shape[0]:  # move the rows still needed to the front
            lo = self._pos - keep
            for a in self._ring:
                a[:keep] = a[lo:self._pos]
            self._pos = keep
        at = slice(self._pos, self._pos + k)
        ring_share[at], ring_contact[at], ring_grasp[at], ring_t[at] = share, contact, grasp, times
        # each hop's share averaged over the last w hops (lowpass_s): the test's moving average
        smooth = ring_smooth[at]
        first = self._pos - w + 1
        smooth[...] = ring_share[first:first + k]
        for j in range(1, w):
            smooth += ring_share[first + j:first + j + k]
        if w > 1:
            smooth /= w
        self._pos += k
        self._count += k

    def _recent(self, n: int) -> tuple[np.ndarray, ...]:
        """The newest ``n`` hops of the ring, oldest first (views)."""
        return tuple(a[self._pos - n:self._pos] for a in self._ring)

    # ---- the test
    def update(self, hops: HopInputs) -> list[HopResult]:
        out: list[HopResult] = []
        k = hops.n
        start = self._count
        # evaluate at the hops whose running number is a multiple of the test interval
        due = range(self._every - 1 - start % self._every, k, self._every)
        pulses: dict[int, Pulse | None] = {}
        done = 0
        for i in due:
            self._push(_slice(hops, done, i + 1))
            done = i + 1
            pulses[i] = self._test()
        if done < k:
            self._push(_slice(hops, done, k))
        t_s, dev = hops.t_s.tolist(), hops.device_time_s.tolist()
        for i in range(k):
            if i in pulses:
                self._step_test(pulses[i])
            else:
                self._since_positive += 1
            if self._active is None and not self._fresh:
                out.append((None, ()))  # none raised and no positive test waiting (what _decide says)
            else:
                out.append(self._decide(t_s[i], dev[i]))
        return out

    def _step_test(self, pulse: Pulse | None) -> None:
        if pulse is None:
            self._streak = []
            self._since_positive += 1
            return
        self._since_positive = 0
        tol = self.settings.rate_tolerance
        if self._streak and abs(pulse.rate_hz - self._streak[-1].rate_hz) > tol * self._streak[-1].rate_hz:
            self._streak = []
        self._streak = [*self._streak[-(self.settings.confirm - 1):], pulse] if self.settings.confirm > 1 \
            else [pulse]
        self._fresh = True

    def _decide(self, t_s: float, dev: float) -> HopResult:
        st = self.settings
        if self._active is None:
            if len(self._streak) >= st.confirm and self._fresh:
                self._fresh = False
                message, taxels, bpm = self._describe(self._streak[-1])
                edge = self.raise_(t_s, dev, message, taxels, bpm)
                return edge, (edge,)
            return None, ()
        if self._since_positive >= self._off_hops:
            why = self._last_reason or "no pulse under the jaw"
            edge = self.drop(t_s, dev, f"vessel cleared: {why}", self._active.taxels)
            self._streak = []
            return None, (edge,)
        if self._streak and self._fresh:
            self._fresh = False
            self.restate(*self._describe(self._streak[-1]), t_s)
        return self._active, ()

    def _describe(self, pulse: Pulse) -> tuple[str, tuple, float]:
        bpm = 60.0 * pulse.rate_hz
        taxels = taxel_tuple(pulse.band)
        return (f"vessel: pulse at {bpm:.0f}/min under {describe_taxels(taxels)}", taxels, bpm)

    def _test(self) -> Pulse | None:
        st = self.settings
        rows, cols = self._shape
        n_all = min(self._count, self._capacity)
        if n_all < self._min_hops:
            self._last_reason = "no steady grasp to feel a pulse"
            return None
        _, smoothed, contact, grasp, times = self._recent(n_all)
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
        contact, grasp = contact[-n:], grasp[-n:]
        held = contact.all(axis=0)  # a band must be in contact throughout
        if held.sum() < self._min_taxels:
            self._last_reason = "too few taxels in contact to feel a pulse"
            return None
        # each taxel's share smoothed over lowpass_s (the ring keeps it per hop), the averages that lie
        # inside the span, every step-th one, the newest kept; a taxel off the tissue carries nothing,
        # tells nothing and stays 0 throughout
        w = self._smooth
        last = smoothed.shape[0] - 1
        smooth = smoothed[last - (n - w) + (n - w) % self._step:last + 1:self._step]
        m = smooth.shape[0]
        dt = self._step * self.context.hop_s
        trend, bases, admissible = _bases(m, dt, tuple(self._rates.tolist()), st.min_cycles)
        if not admissible.any():
            return None
        if self._y is None or self._y.shape[0] < m or self._y.shape[1] != smooth.shape[1]:
            self._y = np.empty((self._capacity, smooth.shape[1]))
        y = np.matmul(trend, trend.T @ smooth, out=self._y[:m])
        np.subtract(smooth, y, out=y)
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
        with np.errstate(invalid="ignore", divide="ignore"):
            explained = np.where(variance > 0, power[f] / variance, 0.0)  # 0 off the tissue
        z = coef[f, 0] + 1j * coef[f, 1]
        amp = np.abs(z)
        strong = (explained >= st.min_explained) & held
        if not strong.any():
            return None
        s = int(np.argmax(np.where(strong, amp, -1.0)))
        in_phase = np.real(z * np.conj(z[s])) >= math.cos(math.radians(st.max_phase_deg)) * amp * amp[s]
        member = strong & in_phase & (amp >= st.min_relative_amplitude * amp[s])
        labels, _ = ndimage.label(member.reshape(rows, cols), structure=_EIGHT)
        band = labels == labels.flat[s]
        if band.sum() < self._min_taxels:
            return None
        # the strongest taxel's pulse amplitude in newtons: share amplitude times the mean grasp
        amplitude_n = float(amp[s] * math.sqrt(2.0 / m) * grasp.mean())
        if amplitude_n < st.min_pulse_n:
            return None
        return Pulse(rate_hz, band, amplitude_n)


def _slice(hops: HopInputs, a: int, b: int) -> HopInputs:
    if a == 0 and b == hops.n:  # all of them (a live block's one hop): no copy of every field
        return hops
    return HopInputs(*(getattr(hops, f)[a:b] for f in ("t_s", "device_time_s", "grasp_force_n", "total_force_n",
                                                       "contact", "modulus_kpa", "modulus_lo_kpa", "flag",
                                                       "class_index", "pressure_contrast",
                                                       "pressure_contrast_se")))


@functools.lru_cache(maxsize=32)
def _bases(m: int, dt_s: float, rates: tuple[float, ...], min_cycles: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal quadratic trend ``(m, 3)``, per rate an orthonormal cos/sin pair free of the trend
    ``(2 * rates, m)``, and which rates fit ``min_cycles`` periods in ``m`` samples ``dt_s`` apart."""
    t = (np.arange(m) - (m - 1) / 2.0) * dt_s
    trend, _ = np.linalg.qr(np.stack([np.ones(m), t, t * t], axis=1))
    out = np.empty((len(rates), 2, m))
    for j, f in enumerate(rates):
        pair = np.stack([np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)], axis=1)
        pair -= trend @ (trend.T @ pair)
        q, _ = np.linalg.qr(pair)
        out[j] = q.T
    admissible = np.asarray(rates) * m * dt_s >= min_cycles
    return trend, out.reshape(2 * len(rates), m), admissible
