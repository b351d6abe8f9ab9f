"""The health checks' arithmetic, hop by hop and taxel by taxel, compiled (numba): ``HealthMonitor.update``'s core.

One call runs every hop a block closes through every check of feedback/health.py
(its docstring says what each check is): the films' flat runs and dead latch,
dropouts, noise, offsets against the neighbours', the gain check on every
GAIN_EVERY-th hop of the stream, and each taxel's worst fault. The state carried
from block to block is the caller's arrays, updated in place, so a stream cut
into blocks of any size takes the same steps in the same order: one hop's
smoothing is ``alpha x + (1 - alpha) e`` where the hop is seen, whatever block it
is in.

Why compiled: the same checks as numpy array operations cost a few hundred numpy
calls per block whatever its size, and the live window's blocks close one hop
each (docs/pipeline.md, "The live per-hop path"). Compiled once at import
(``cache=True``: later processes load it from ``__pycache__``); the benchmark
``bench_scale --compile`` states the first run's compile and a cached import.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

RAIL_COUNT = 32767
GAIN_EVERY = 4  # the gain check reads every 4th hop (100 ms at the 25 ms hop)
# an offset follows its quiet hops this slowly: over about four grasp cycles (each leaves half a second of
# them), so that a release's tail, which differs with the load, is a constant share and a drift its trend
OFFSET_ALPHA = 1.0 / 80
DEAD, STUCK, INTERMITTENT, NOISY, GAIN = 1, 2, 3, 4, 5  # TaxelFault's codes: the lowest is the worst
_BIG = 1.7976931348623157e308  # np.nan_to_num's infinity


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _before(a: float, b: float) -> bool:
    """Sort order with NaN last (numpy's)."""
    return a < b or (math.isnan(b) and not math.isnan(a))


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sorted_median(a: np.ndarray, n: int) -> float:
    """``feedback.health``'s NaN median of the first ``n`` values of ``a`` (sorted in place, NaN last): the
    mean of the middle pair of the finite values, NaN where there is none."""
    if n > 16:  # a class of taxels
        a[:n] = np.sort(a[:n])
    else:  # 8 neighbours: an insertion sort
        for i in range(1, n):
            v = a[i]
            j = i - 1
            while j >= 0 and _before(v, a[j]):
                a[j + 1] = a[j]
                j -= 1
            a[j + 1] = v
    finite = 0
    for i in range(n):
        if math.isfinite(a[i]):
            finite += 1
    if finite == 0:
        return np.nan
    return 0.5 * (a[(finite - 1) // 2] + a[finite // 2])


@njit(cache=True, nogil=True, error_model="numpy")
def _smallest(a: np.ndarray, n: int, k: int) -> float:
    """The ``k``-th smallest of the first ``n`` values of ``a`` (no NaN), partially reordering them in place."""
    lo, hi = 0, n - 1
    while lo < hi:  # quickselect, the middle of three as the pivot
        mid = (lo + hi) // 2
        x, y, z = a[lo], a[mid], a[hi]
        pivot = max(min(x, y), min(max(x, y), z))
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return a[k]
    return a[k]


@njit(cache=True, nogil=True, error_model="numpy")
def _plane_median(a: np.ndarray, scratch: np.ndarray) -> float:
    """``np.median`` of a film's plane ``a``: the mean of the middle pair (the same order statistics,
    whichever way they are found), NaN if any value is NaN."""
    n = a.size
    flat = a.ravel()
    for i in range(n):
        if math.isnan(flat[i]):
            return np.nan
        scratch[i] = flat[i]
    lower = _smallest(scratch, n, (n - 1) // 2)
    if n % 2:
        return (lower + lower) / 2.0
    upper = scratch[n // 2]  # the smallest of those above the lower middle, which quickselect left after it
    for i in range(n // 2 + 1, n):
        if scratch[i] < upper:
            upper = scratch[i]
    return (lower + upper) / 2.0


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _neighbour_median(v: np.ndarray, tmp: np.ndarray) -> float:
    """``_sorted_median`` of the 8 values ``v`` (left as they are). NaN taken as +inf sorts the same
    prefix as the NaN-last sort (-inf, the finite values, then the rest), and the median reads only the
    finite values' places in it: so a sorting network of 19 comparisons, without branches."""
    finite = 0
    for i in range(8):
        x = v[i]
        finite += math.isfinite(x)
        tmp[i] = np.inf if math.isnan(x) else x
    if finite == 0:
        return np.nan
    a0, a1, a2, a3, a4, a5, a6, a7 = tmp[0], tmp[1], tmp[2], tmp[3], tmp[4], tmp[5], tmp[6], tmp[7]
    a0, a2 = min(a0, a2), max(a0, a2)
    a1, a3 = min(a1, a3), max(a1, a3)
    a4, a6 = min(a4, a6), max(a4, a6)
    a5, a7 = min(a5, a7), max(a5, a7)
    a0, a4 = min(a0, a4), max(a0, a4)
    a1, a5 = min(a1, a5), max(a1, a5)
    a2, a6 = min(a2, a6), max(a2, a6)
    a3, a7 = min(a3, a7), max(a3, a7)
    a0, a1 = min(a0, a1), max(a0, a1)
    a2, a3 = min(a2, a3), max(a2, a3)
    a4, a5 = min(a4, a5), max(a4, a5)
    a6, a7 = min(a6, a7), max(a6, a7)
    a2, a4 = min(a2, a4), max(a2, a4)
    a3, a5 = min(a3, a5), max(a3, a5)
    a1, a4 = min(a1, a4), max(a1, a4)
    a3, a6 = min(a3, a6), max(a3, a6)
    a1, a2 = min(a1, a2), max(a1, a2)
    a3, a4 = min(a3, a4), max(a3, a4)
    a5, a6 = min(a5, a6), max(a5, a6)
    tmp[0], tmp[1], tmp[2], tmp[3], tmp[4], tmp[5], tmp[6], tmp[7] = a0, a1, a2, a3, a4, a5, a6, a7
    return 0.5 * (tmp[(finite - 1) // 2] + tmp[finite // 2])


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _nan_to_num(v: float) -> float:
    if math.isnan(v):
        return 0.0
    if math.isinf(v):
        return _BIG if v > 0 else -_BIG
    return v


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _observe(lr, lt, r, c, nr, nt, tmp, er, et, obs, a_gain, coherence) -> float:
    """One taxel's observation of the gain check, where its neighbours agree: its ratio's and its total
    force's departures from their medians, smoothed into ``er``, ``et``; its count of observations."""
    if not (math.isfinite(lr[r, c]) and math.isfinite(lt[r, c])):
        return obs[r, c]  # no departure to take (no fresh ratio, or no contact): its neighbours are not read
    rows, cols = lr.shape
    i = have = 0
    for rr in range(r - 1, r + 2):  # the 8 neighbours in row order, NaN beyond the array
        for cc in range(c - 1, c + 2):
            if rr != r or cc != c:
                inside = 0 <= rr < rows and 0 <= cc < cols
                nr[i] = lr[rr, cc] if inside else np.nan
                nt[i] = lt[rr, cc] if inside else np.nan
                have += math.isfinite(nr[i])
                i += 1
    if have < 3:
        return obs[r, c]
    mr = _neighbour_median(nr, tmp)
    dr, dt = lr[r, c] - mr, lt[r, c] - _neighbour_median(nt, tmp)
    if not (math.isfinite(dr) and math.isfinite(dt)):
        return obs[r, c]
    for i in range(8):
        nt[i] = abs(nr[i] - mr)
    if _neighbour_median(nt, tmp) < coherence:  # the neighbours' spread
        er[r, c] = a_gain * dr + (1.0 - a_gain) * er[r, c]
        et[r, c] = a_gain * dt + (1.0 - a_gain) * et[r, c]
        obs[r, c] += 1.0
    return obs[r, c]


@njit(cache=True, nogil=True, error_model="numpy")
def _gain_check(lr, lt, rim, er, et, obs, gain, gain_film, a_gain, min_obs, gain_floor, gain_scatter, coherence):
    """One checked hop's gain check on its log ratios ``lr`` and log total forces ``lt`` (rows, cols), NaN
    where there is none: updates the smoothed departures ``er``, ``et``, the observation counts ``obs``,
    the latch ``gain`` and the film at fault ``gain_film`` (0 rigid, 1 total) in place."""
    rows, cols = lr.shape
    nr = np.empty(8)
    nt = np.empty(8)
    tmp = np.empty(8)
    enough = np.zeros((rows, cols), np.bool_)
    for r in range(rows):
        for c in range(cols):
            enough[r, c] = _observe(lr, lt, r, c, nr, nt, tmp, er, et, obs, a_gain, coherence) >= min_obs
    # the total's departure relative to the taxels of the same rim position (the rim carries more load)
    et_rim = et.copy()
    values = np.empty(rows * cols)
    for where in range(3):
        n = 0
        for r in range(rows):
            for c in range(cols):
                if rim[r, c] == where:
                    values[n] = et[r, c] if enough[r, c] else np.nan
                    n += 1
        if n == 0:  # an array too small to have an inside (or edges between its corners)
            continue
        med = _nan_to_num(_sorted_median(values, n))
        for r in range(rows):
            for c in range(cols):
                if rim[r, c] == where:
                    et_rim[r, c] -= med
    n = rows * cols
    for r in range(rows):
        for c in range(cols):
            values[r * cols + c] = er[r, c] if enough[r, c] else np.nan
    spread_all = np.empty(n)
    centre = _sorted_median(values.copy(), n)
    for i in range(n):
        spread_all[i] = abs(values[i] - centre)
    mad = _nan_to_num(_sorted_median(spread_all, n))
    limit = max(gain_floor, gain_scatter * 1.4826 * mad)
    for r in range(rows):
        for c in range(cols):
            e, t = er[r, c], et_rim[r, c]
            moved = enough[r, c] and abs(e) > limit and e * t < 0.25 * e * e
            if moved:
                gain[r, c] = True
            elif not enough[r, c] or abs(e) < 0.6 * limit:
                gain[r, c] = False
            gain_film[r, c] = 1 if e * t < -0.5 * e * e else 0


_F4, _F3, _F2 = "float64[:, :, :, ::1]", "float64[:, :, ::1]", "float64[:, ::1]"
_B3, _B2, _I3 = "boolean[:, :, ::1]", "boolean[:, ::1]", "int8[:, :, ::1]"
# the one signature, compiled at import (a stream's first block does not wait for it) and cached
_SIGNATURE = (f"void({_F4}, {_F4}, float64, {_B3}, {_F3}, {_B3}, {_F3}, int8[:, ::1], int64, int64, int64, "
              + "float64, " * 9 + "boolean, " + "float64, " * 5
              + f"{_F3}, {_F3}, {_B3}, {_F3}, {_B3}, {_B3}, {_F3}, {_B3}, {_F3}, {_F3}, "
              + f"{_F2}, {_F2}, {_F2}, {_B2}, int8[:, ::1], {_I3}, {_I3}, {_F4}, {_F4})")


@njit(_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def health_hops(d3, mean, var_div, contact, ratio, fresh, total_force_n, rim, first_hop, dead_hops, alive_hops,
                min_noise2, a_int, tau_s, hop_s, intermittent_on, intermittent_off, a_noise, noisy_on, noisy_off,
                gain_on, a_gain, min_obs, gain_floor, gain_scatter, coherence,
                flat_run, live_run, dead, share, was_flat, intermittent, noise, noisy, offset, offset_seen,
                er, et, obs, gain, gain_film,
                fault, films_at_fault, offset_out, noise_out):
    """k hops of the health checks: ``d3``, ``mean`` (k, films, rows, cols) as the signal stage summed them,
    ``contact``, ``ratio``, ``fresh``, ``total_force_n`` (k, rows, cols); the stream's hop index of the first
    one; the settings; the state (films, rows, cols) and (rows, cols), updated in place; writes each hop's
    ``fault``, ``films_at_fault`` (k, rows, cols) and ``offset_out``, ``noise_out`` (k, films, rows, cols)."""
    k, f, rows, cols = d3.shape
    var = np.empty((rows, cols))
    flat = np.empty((f, rows, cols), np.bool_)
    median = np.empty(f)
    scratch = np.empty(rows * cols)
    codes = np.empty((f, rows, cols), np.int8)
    lr = np.empty((rows, cols))
    lt = np.empty((rows, cols))
    a_int, a_noise = min(a_int, 0.999), min(a_noise, 0.999)
    for j in range(k):
        for fi in range(f):
            notflat = 0
            for r in range(rows):
                for c in range(cols):
                    var[r, c] = d3[j, fi, r, c] / var_div
                    flat[fi, r, c] = d3[j, fi, r, c] == 0
                    notflat += not flat[fi, r, c]
            median[fi] = _plane_median(var, scratch)
            # the array's same films show their noise: a film that does not is at fault
            alive = notflat / (rows * cols) >= 0.5 and median[fi] >= min_noise2
            for r in range(rows):
                for c in range(cols):
                    fl = flat[fi, r, c]
                    flat_fault = fl and alive
                    flat_run[fi, r, c] = flat_run[fi, r, c] + 1.0 if flat_fault else 0.0
                    live_run[fi, r, c] = live_run[fi, r, c] + 1.0 if not fl else 0.0
                    if flat_run[fi, r, c] >= dead_hops:
                        dead[fi, r, c] = True
                    elif live_run[fi, r, c] >= alive_hops:
                        dead[fi, r, c] = False
                    # dropouts: the onsets of flat stretches, as a rate smoothed over the intermittent tau
                    if alive:
                        onset = 1.0 if flat_fault and not was_flat[fi, r, c] else 0.0
                        share[fi, r, c] = a_int * onset + (1.0 - a_int) * share[fi, r, c]
                    was_flat[fi, r, c] = flat_fault
                    per_tau = share[fi, r, c] * tau_s / hop_s  # onsets within the last tau
                    if per_tau >= intermittent_on:
                        intermittent[fi, r, c] = True
                    elif per_tau < intermittent_off:
                        intermittent[fi, r, c] = False
                    lv = np.log(d3[j, fi, r, c] / var_div / median[fi])
                    if math.isfinite(lv) and not fl:
                        noise[fi, r, c] = a_noise * lv + (1.0 - a_noise) * noise[fi, r, c]
                    if noise[fi, r, c] > noisy_on:
                        noisy[fi, r, c] = True
                    elif noise[fi, r, c] < noisy_off:
                        noisy[fi, r, c] = False
                    # the offset against the neighbours' mean, tracked only while no neighbour is in contact
                    total, n, touched = 0.0, 0, False
                    for rr in range(r - 1, r + 2):  # the 8 neighbours in row order, as in the gain check
                        for cc in range(c - 1, c + 2):
                            if (rr != r or cc != c) and 0 <= rr < rows and 0 <= cc < cols:
                                touched = touched or contact[j, rr, cc]
                                v = mean[j, fi, rr, cc]
                                if math.isfinite(v):
                                    total += v
                                    n += 1
                    around = total / n if n > 0 else np.nan
                    if not touched and not fl and math.isfinite(around):
                        offset[fi, r, c] = OFFSET_ALPHA * (mean[j, fi, r, c] - around) \
                            + (1.0 - OFFSET_ALPHA) * offset[fi, r, c]
                        offset_seen[fi, r, c] += 1.0
                    offset_out[j, fi, r, c] = offset[fi, r, c] if offset_seen[fi, r, c] > 0 else np.nan
                    # the film's fault but a gain moved, the worst (lowest code) of those it has
                    code = 0
                    if dead[fi, r, c]:
                        level = abs(mean[j, fi, r, c])
                        if 0.5 <= level < RAIL_COUNT - 1:
                            code = STUCK
                        elif level < 0.5 or level >= RAIL_COUNT - 1:
                            code = DEAD
                    if code == 0 and intermittent[fi, r, c]:
                        code = INTERMITTENT
                    if code == 0 and noisy[fi, r, c]:
                        code = NOISY
                    codes[fi, r, c] = code
                    noise_out[j, fi, r, c] = np.sqrt(np.exp(noise[fi, r, c]) * median[fi])
        if gain_on and (first_hop + j) % GAIN_EVERY == 0:  # a window's reading changes little in a few hops
            for r in range(rows):
                for c in range(cols):
                    q = ratio[j, r, c]
                    lr[r, c] = np.log(q) if fresh[j, r, c] and q > 0 else np.nan
                    t = total_force_n[j, r, c]
                    lt[r, c] = np.log(t) if contact[j, r, c] and t > 0 else np.nan
            _gain_check(lr, lt, rim, er, et, obs, gain, gain_film, min(a_gain, 0.999), min_obs, gain_floor,
                        gain_scatter, coherence)
        # each taxel's worst fault (the lowest code) and the films it is on (bit 0 the first film)
        for r in range(rows):
            for c in range(cols):
                worst, bits = 0, 0
                for fi in range(f):
                    code = codes[fi, r, c]
                    if code == 0 and gain_on and gain[r, c] and gain_film[r, c] == fi:
                        code = GAIN
                    if code and (worst == 0 or code < worst):
                        worst, bits = code, 0
                    if code and code == worst:
                        bits |= 1 << fi
                fault[j, r, c] = worst
                films_at_fault[j, r, c] = bits
