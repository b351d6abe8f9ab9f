"""The health checks as numpy array operations: the plain statement ``feedback.health_core`` is tested against.

This is the vectorised implementation the pipeline ran before the checks were
compiled (feedback/health.py at the parent of the commit that added
feedback/health_core.py), kept only as a reference for the tests: the same
checks, the same order of operations, vectorised over the hops of a block.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.signal import lfilter

from feedback.adaptive_window import running_max, running_sum
from feedback.health import HealthSettings, HopHealth, TaxelFault
from feedback.health_core import GAIN_EVERY, OFFSET_ALPHA, RAIL_COUNT


class ReferenceHealthMonitor:
    """``feedback.health.HealthMonitor`` as numpy array operations vectorised over a block's hops (the
    implementation before the compiled core): the statement the core is checked against."""

    def __init__(self, rows: int, cols: int, films: int, hop_s: float, settings: HealthSettings | None = None) -> None:
        self.shape = (rows, cols)
        self.films = films
        self.hop_s = hop_s
        self.settings = settings or HealthSettings()
        st = self.settings
        self._dead_hops = max(1, round(st.dead_after_s / hop_s))
        self._alive_hops = max(1, round(st.alive_after_s / hop_s))
        self._a_int = min(1.0, hop_s / st.intermittent_tau_s)
        self._a_noise = min(1.0, hop_s / st.noise_tau_s)
        self._a_gain = 1.0 / st.gain_observations
        rim = np.zeros(self.shape, np.int8)  # 0 inside, 1 on an edge, 2 at a corner of the face
        rim[[0, -1], :] += 1
        rim[:, [0, -1]] += 1
        self._rim = rim
        self.reset()

    def reset(self) -> None:
        f, (r, c) = self.films, self.shape
        self._flat_run = np.zeros((f, r, c))
        self._live_run = np.zeros((f, r, c))
        self._dead = np.zeros((f, r, c), bool)
        self._flat_share = np.zeros((f, r, c))
        self._was_flat = np.zeros((f, r, c), bool)
        self._intermittent = np.zeros((f, r, c), bool)
        self._noise = np.zeros((f, r, c))
        self._noisy = np.zeros((f, r, c), bool)
        self._er = np.zeros((r, c))
        self._et = np.zeros((r, c))
        self._obs = np.zeros((r, c))
        self._gain = np.zeros((r, c), bool)
        self._gain_before = np.zeros((r, c), bool)  # the last checked hop's answer, for the hops after it
        self._gain_film_before = np.zeros((r, c), np.int8)
        self._hops = 0
        self._offset = np.zeros((f, r, c))
        self._offset_seen = np.zeros((f, r, c))

    def gain_departure(self) -> np.ndarray:
        """Each taxel's smoothed log force ratio against its coherent neighbours' ``(rows, cols)``, as the
        gain check last read it: a rigid film's gain moved by g departs by log g, a total film's by -log g."""
        return self._er.copy()

    def update(self, d3_counts2: np.ndarray, mean_counts: np.ndarray, hop_frames: int, ratio: np.ndarray,
               fresh: np.ndarray, total_force_n: np.ndarray, contact: np.ndarray) -> HopHealth:
        """k hops: ``d3_counts2``, ``mean_counts`` ``(k, 2, taxels)`` as the signal stage summed them; the
        hops' force ratio, fresh-reading mask, total force and contact ``(k, rows, cols)``."""
        k = d3_counts2.shape[0]
        f = self.films
        shape = (k, f, *self.shape)
        d3 = d3_counts2[:, 2 - f:].reshape(shape) if f == 1 else d3_counts2.reshape(shape)
        mean = mean_counts[:, 2 - f:].reshape(shape) if f == 1 else mean_counts.reshape(shape)
        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN medians: no neighbour to compare
            var = d3 / (20.0 * max(hop_frames - 3, 1))  # white noise of RMS s: E[(third difference)^2] = 20 s^2
            flat = d3 == 0
            median = _median_of_planes(var)
            # the array's same films show their noise: a film that does not is at fault (a noise-free
            # signal, synthetic or of a board with sub-count noise, is flat at times and proves nothing)
            alive = ((~flat).mean(axis=(2, 3), keepdims=True) >= 0.5) & (median >= self.settings.min_noise_counts ** 2)
            flat_fault = flat & alive
            flat_run = _runs(flat_fault, self._flat_run)
            live_run = _runs(~flat, self._live_run)
            dead = _latch(flat_run >= self._dead_hops, live_run >= self._alive_hops, self._dead)
            # dropouts: the onsets of flat stretches, as a rate (onsets per hop) smoothed over intermittent_tau_s
            was_flat = np.concatenate([self._was_flat[None], flat_fault[:-1]])
            onsets = flat_fault & ~was_flat
            share = _ewma(onsets.astype(float), np.broadcast_to(alive, shape), self._a_int, self._flat_share)
            per_tau = share * self.settings.intermittent_tau_s / self.hop_s  # onsets within the last tau
            intermittent = _latch(per_tau >= self.settings.intermittent_on, per_tau < self.settings.intermittent_off,
                                  self._intermittent)
            lv = np.log(var / median)
            seen = np.isfinite(lv) & ~flat
            noise = _ewma(np.where(seen, lv, 0.0), seen, self._a_noise, self._noise)
            noisy = _latch(noise > 2 * math.log(self.settings.noisy_ratio),
                           noise < 2 * math.log(self.settings.noisy_clear_ratio), self._noisy)
            # the offset against the neighbours' (out of contact a release's tail is common to a neighbourhood,
            # a film's own drift is not), tracked only while no neighbour is in contact: never under a held
            # grasp, but while the jaw is open even on a taxel whose own drift reads as a contact
            around = _neighbour_mean(mean.reshape(k * f, *self.shape)).reshape(shape)
            quiet = ~_neighbour_any(contact)[:, None] & ~flat & np.isfinite(around)
            offset = _ewma(np.where(quiet, mean - around, 0.0), quiet, OFFSET_ALPHA, self._offset)
            offset_seen = self._offset_seen + running_sum(quiet)
            if f == 2 and self.settings.gain_check:
                # every GAIN_EVERY-th hop of the stream: a window's reading changes little in a few hops
                picked = np.flatnonzero((self._hops + np.arange(k)) % GAIN_EVERY == 0)
                if len(picked):
                    gain_picked, film_picked = self._gain_check(ratio[picked], fresh[picked], total_force_n[picked],
                                                                contact[picked])
                else:
                    gain_picked = film_picked = np.zeros((1, *self.shape), np.int8)
                at = np.searchsorted(picked, np.arange(k), side="right") - 1  # the latest checked hop
                before = at < 0
                gain = np.where(before[:, None, None], self._gain_before, gain_picked[np.maximum(at, 0)])
                gain_film = np.where(before[:, None, None], self._gain_film_before, film_picked[np.maximum(at, 0)])
                if len(picked):
                    self._gain_before, self._gain_film_before = gain_picked[-1], film_picked[-1]
            else:
                gain, gain_film = np.zeros((k, *self.shape), bool), None
            self._hops += k
        self._flat_run, self._live_run, self._dead = flat_run[-1], live_run[-1], dead[-1]
        self._flat_share, self._intermittent, self._was_flat = share[-1], intermittent[-1], flat_fault[-1]
        self._noise, self._noisy, self._offset, self._offset_seen = noise[-1], noisy[-1], offset[-1], offset_seen[-1]
        return self._combine(dead, mean, intermittent, noisy, gain, gain_film,
                             np.where(offset_seen > 0, offset, np.nan), np.sqrt(np.exp(noise) * median))

    def _gain_check(self, ratio, fresh, total_force_n, contact):
        """(gain moved (k, rows, cols), the film at fault: 0 rigid, 1 total)."""
        st = self.settings
        lr = np.log(np.where(fresh & (ratio > 0), ratio, np.nan))
        lt = np.log(np.where(contact & (total_force_n > 0), total_force_n, np.nan))
        nr, nt = _neighbours(lr), _neighbours(lt)
        mr, mt = _nanmedian(nr, axis=1), _nanmedian(nt, axis=1)
        spread = _nanmedian(np.abs(nr - mr[:, None]), axis=1)
        dr, dt = lr - mr, lt - mt
        obs = (np.isfinite(dr) & np.isfinite(dt) & (np.isfinite(nr).sum(axis=1) >= 3) & (spread < st.coherence))
        er = _ewma(np.where(obs, dr, 0.0), obs, self._a_gain, self._er)
        et = _ewma(np.where(obs, dt, 0.0), obs, self._a_gain, self._et)
        n_obs = self._obs + running_sum(obs)
        enough = n_obs >= st.gain_min_observations
        # the total's departure relative to the taxels of the same rim position (the rim carries more load)
        et_rim = et.copy()
        for where in range(3):
            at = self._rim == where
            if not at.any():  # an array too small to have an inside (or edges between its corners)
                continue
            seen = enough[:, at]
            med = _nanmedian(np.where(seen, et[:, at], np.nan), axis=1)
            et_rim[:, at] -= np.nan_to_num(med)[:, None]
        departures = np.where(enough, er, np.nan).reshape(er.shape[0], -1)
        mad = _nanmedian(np.abs(departures - _nanmedian(departures, axis=1, keepdims=True)), axis=1)
        limit = np.maximum(st.gain_floor, st.gain_scatter * 1.4826 * np.nan_to_num(mad))[:, None, None]
        moved = enough & (np.abs(er) > limit) & (er * et_rim < 0.25 * er * er)
        gain = _latch(moved, ~enough | (np.abs(er) < 0.6 * limit), self._gain)
        self._er, self._et, self._obs, self._gain = er[-1], et[-1], n_obs[-1], gain[-1]
        return gain, (er * et_rim < -0.5 * er * er).astype(np.int8)

    def _combine(self, dead, mean, intermittent, noisy, gain, gain_film, offset, noise_rms) -> HopHealth:
        """Each taxel's worst fault and the films it is on (bit 0 the first film)."""
        level = np.abs(mean)
        per_film = np.zeros(dead.shape, np.int8)  # (k, films, rows, cols)
        for code, where in ((TaxelFault.GAIN, None), (TaxelFault.NOISY, noisy),
                            (TaxelFault.INTERMITTENT, intermittent),
                            (TaxelFault.STUCK, dead & (level >= 0.5) & (level < RAIL_COUNT - 1)),
                            (TaxelFault.DEAD, dead & ((level < 0.5) | (level >= RAIL_COUNT - 1)))):
            if where is None:
                if gain_film is None:
                    continue
                where = np.stack([gain & (gain_film == 0), gain & (gain_film == 1)], axis=1)
            per_film = np.where(where, np.int8(code), per_film)  # the worst (lowest code) last
        present = np.where(per_film == 0, 99, per_film)
        worst = present.min(axis=1)
        fault = np.where(worst == 99, 0, worst).astype(np.int8)
        bits = (1 << np.arange(self.films, dtype=np.int8)).reshape(1, -1, 1, 1)
        films = ((per_film == fault[:, None]) & (fault[:, None] > 0)).astype(np.int8)
        films = (films * bits).sum(axis=1).astype(np.int8)
        return HopHealth(fault, films, offset, noise_rms)


def _nanmedian(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """The median along ``axis`` of the finite values (NaN where there is none): ``np.nanmedian``'s answer
    by one sort (NaN sorts last), without its masked arrays, which cost ten times more here."""
    if a.shape[axis] == 0:  # nothing to take the median of
        shape = list(a.shape)
        shape[axis] = 1
        out = np.full(shape, np.nan)
        return out if keepdims else np.squeeze(out, axis=axis)
    a = np.sort(a, axis=axis)
    n = np.isfinite(a).sum(axis=axis, keepdims=True)
    lo = np.take_along_axis(a, np.maximum((n - 1) // 2, 0), axis=axis)
    hi = np.take_along_axis(a, np.maximum(n // 2, 0) - (n == 0), axis=axis)
    out = np.where(n > 0, 0.5 * (lo + hi), np.nan)
    return out if keepdims else np.squeeze(out, axis=axis)


def _median_of_planes(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=(2, 3), keepdims=True)`` of ``(k, films, rows, cols)``: numpy's own steps (one
    partition at the middle and the last place, the mean of the middle pair, NaN if a NaN sorts last),
    the same numbers without its generic reduction's Python (a tenth of a live hop's health check)."""
    k, f = a.shape[:2]
    flat = a.reshape(k, f, -1)
    n = flat.shape[-1]
    part = np.partition(flat, [(n - 1) // 2, n // 2, n - 1], axis=-1)
    median = (part[..., (n - 1) // 2] + part[..., n // 2]) / 2.0
    median = np.where(np.isnan(part[..., -1]), np.nan, median)
    return median.reshape(k, f, 1, 1)


def _neighbour_mean(a: np.ndarray) -> np.ndarray:
    """``(k, rows, cols)``: the mean of each taxel's finite neighbours (NaN where it has none)."""
    k, rows, cols = a.shape
    padded = np.zeros((k, rows + 2, cols + 2))
    have = np.zeros((k, rows + 2, cols + 2))
    finite = np.isfinite(a)
    padded[:, 1:-1, 1:-1] = np.where(finite, a, 0.0)
    have[:, 1:-1, 1:-1] = finite
    total, n = np.zeros(a.shape), np.zeros(a.shape)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                total += padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
                n += have[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / n, np.nan)


def _neighbour_any(a: np.ndarray) -> np.ndarray:
    """``(k, rows, cols)`` bool: whether any of each taxel's 8 neighbours is set."""
    k, rows, cols = a.shape
    padded = np.zeros((k, rows + 2, cols + 2), bool)
    padded[:, 1:-1, 1:-1] = a
    out = np.zeros(a.shape, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                out |= padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
    return out


def _neighbours(a: np.ndarray) -> np.ndarray:
    """``(k, 8, rows, cols)``: each taxel's 8 neighbours, NaN beyond the array."""
    k, rows, cols = a.shape
    padded = np.full((k, rows + 2, cols + 2), np.nan)
    padded[:, 1:-1, 1:-1] = a
    return np.stack([padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
                     for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc], axis=1)


def _ewma(x: np.ndarray, seen: np.ndarray, alpha: float, previous: np.ndarray) -> np.ndarray:
    """``e[j] = e[j-1] + alpha seen[j] (x[j] - e[j-1])`` along axis 0 from ``previous``, vectorised.

    Unrolled, ``e[j] = P[j] (e[-1] + sum_i alpha seen[i] x[i] / P[i])`` with ``P`` the running product
    of ``1 - alpha seen``: taken over stretches short enough that ``P`` stays above e^-20.
    """
    k = x.shape[0]
    out = np.empty(np.broadcast_shapes(x.shape, seen.shape))
    alpha = min(alpha, 0.999)
    if k and np.all(seen):  # every hop seen: the plain recursion, one C loop (scipy's lfilter)
        start = ((1.0 - alpha) * np.broadcast_to(previous, out.shape[1:]))[None]
        if k == 1:  # a live block's one hop: lfilter's one step, alpha x + (1 - alpha) e, without its call
            return alpha * np.broadcast_to(x, out.shape) + start
        return lfilter([alpha], [1.0, alpha - 1.0], np.broadcast_to(x, out.shape), axis=0, zi=start)[0]
    log_keep = math.log1p(-alpha)
    step = max(1, int(20.0 / -log_keep))
    e = previous
    for a in range(0, k, step):
        s = seen[a:a + step]
        p = np.exp(running_sum(s) * log_keep)
        out[a:a + step] = p * (e + running_sum(np.where(s, alpha * x[a:a + step], 0.0) / p))
        e = out[min(k, a + step) - 1]
    return out


def _runs(condition: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """How many hops in a row ``condition`` has held at each hop (axis 0), carrying ``previous``."""
    k = condition.shape[0]
    if k == 1:  # a live block's one hop: the same numbers, one numpy call
        return np.where(condition, previous + 1, 0)
    index = np.arange(1, k + 1, dtype=np.int32).reshape(-1, *([1] * (condition.ndim - 1)))
    last_false = running_max(np.where(condition, np.int32(0), index))
    return index - last_false + np.where(last_false == 0, previous, 0)


def _latch(on: np.ndarray, off: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Raised from a hop where ``on`` holds until one where ``off`` holds (and ``on`` does not)."""
    k = on.shape[0]
    if k == 1:  # a live block's one hop: the same answer, two numpy calls
        return np.where(on, True, np.where(off, False, previous))
    index = np.arange(1, k + 1, dtype=np.int32).reshape(-1, *([1] * (on.ndim - 1)))
    last_on = running_max(np.where(on, index, np.int32(0)))
    last_off = running_max(np.where(off & ~on, index, np.int32(0)))
    return np.where((last_on == 0) & (last_off == 0), previous, last_on > last_off)
