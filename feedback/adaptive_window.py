"""The regression window of each taxel, restarted where its force ratio changed.

A fixed window of W hops answers a step in the ratio only as fast as new hops
replace old ones: 90 % after 0.9 W (449 ms at W = 0.5 s). Its noise cannot be
had with a shorter fixed window, nor with exponential forgetting (of two
windows with the same variance, the rectangular one is the shorter), nor with a
lock-in at the vibration frequency (the least-squares slope already is the
matched filter of the total-film signal: only noise in phase with it counts).
What can be had is both: the full window while the tissue under a taxel stays
the same, and a window that starts at the change when it does not.

So each hop, per taxel, the window is split into its newest ``min_hops`` hops
and the rest; when their slopes differ by more than ``change_z`` standard errors
(both parts' least-squares errors combined) and by more than ``change_rel`` of
the older slope, the ratio has changed: every split of the window is tried and
the window restarts at the one whose two sides differ most. From there it grows
again hop by hop up to W. A restarted window gives a reading once it holds
``min_hops`` hops; its standard error says how much less it has seen. While
nothing changes the window, and so every reading and its noise, is exactly the
fixed window's. docs/pipeline.md has the numbers.

Works on the per-hop integer sums of ``feedback.force_window`` (slots ``_N`` ..
``_BAD``); window sums are differences of running sums of integers held in
float64, exact, so the decisions are the same whatever the chopping of the
stream into blocks.
"""

from __future__ import annotations

import numpy as np

_N, _SX, _SY, _SXX, _SXY, _SYY, _BAD = range(7)
_K = 7
_TAXELS_AT_A_TIME = 512  # taxels at a time for a block of _HOPS_AT_A_TIME hops or more
_HOPS_AT_A_TIME = 40  # ... and proportionally more for fewer hops (a live block's one: all of a 64 x 64 jaw)


def taxels_at_a_time(k: int, per: int) -> int:
    """Taxels at a time for ``k`` hops: ``per`` for a block of ``_HOPS_AT_A_TIME`` hops or more, and as many
    more as keep the arrays the same size for fewer (numpy calls on a few hundred values cost more in
    call overhead than in arithmetic)."""
    return per * max(1, _HOPS_AT_A_TIME // max(k, 1))


def _slope_and_variance(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares slope of y on x and its variance from window sums ``(_K, ...)`` (NaN where undefined)."""
    n = s[_N]
    with np.errstate(invalid="ignore", divide="ignore"):
        sxx = s[_SXX] - s[_SX] * s[_SX] / n
        sxy = s[_SXY] - s[_SX] * s[_SY] / n
        syy = s[_SYY] - s[_SY] * s[_SY] / n
        slope = sxy / sxx
        var = np.maximum(syy - slope * sxy, 0.0) / (n - 2) / sxx
    bad = ~((n > 2) & (sxx > 0))
    return np.where(bad, np.nan, slope), np.where(bad, np.nan, var)


def _signal(s: np.ndarray) -> np.ndarray:
    """Mean square of the total film's dynamic signal (counts^2) from window sums ``(_K, ...)``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return (s[_SXX] - s[_SX] * s[_SX] / s[_N]) / s[_N]


def _changed(recent: np.ndarray, older: np.ndarray, z: float, rel: float,
             min_signal: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(changed, z score) of two parts' slopes: beyond ``z`` combined SEs and ``rel`` of the older.

    Only where both parts carry a dynamic signal of at least ``min_signal`` (mean
    square, counts^2): without one a slope says nothing, and noise alone is no change.
    """
    b_r, v_r = _slope_and_variance(recent)
    b_o, v_o = _slope_and_variance(older)
    diff = np.abs(b_r - b_o)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = diff / np.sqrt(v_r + v_o)
        signal = (_signal(recent) >= min_signal) & (_signal(older) >= min_signal)
        changed = (score > z) & (diff > rel * np.abs(b_o)) & signal
    return np.where(np.isfinite(score), changed, False), np.where(np.isfinite(score), score, 0.0)


def _centred(s: np.ndarray, min_signal: np.ndarray | float) -> tuple[np.ndarray, ...]:
    """Slope, its variance, whether it is defined and whether the part carries ``min_signal``: the
    arithmetic of ``_slope_and_variance`` and ``_signal``, with fewer temporaries."""
    n, sx, sy = s[_N], s[_SX], s[_SY]
    t = np.multiply(sx, sx)
    t /= n
    sxx = np.subtract(s[_SXX], t)
    np.multiply(sx, sy, out=t)
    t /= n
    sxy = np.subtract(s[_SXY], t)
    np.multiply(sy, sy, out=t)
    t /= n
    resid = np.subtract(s[_SYY], t)  # syy
    slope = np.divide(sxy, sxx)
    np.multiply(slope, sxy, out=t)
    resid -= t
    var = np.maximum(resid, 0.0, out=resid)
    np.subtract(n, 2, out=t)
    var /= t
    var /= sxx
    ok = n > 2
    ok &= sxx > 0
    np.divide(sxx, n, out=t)
    signal = t >= min_signal
    return slope, var, ok, signal


def _changed_fast(recent: np.ndarray, older: np.ndarray, z: float, rel: float,
                  min_signal: np.ndarray | float = 0.0) -> np.ndarray:
    """``_changed(...)[0]``, the same decisions from the same arithmetic, with fewer passes."""
    with np.errstate(invalid="ignore", divide="ignore"):
        b_r, v_r, ok_r, sig_r = _centred(recent, min_signal)
        b_o, v_o, ok_o, sig_o = _centred(older, min_signal)
        diff = np.subtract(b_r, b_o, out=b_r)
        np.abs(diff, out=diff)
        v_r += v_o
        np.sqrt(v_r, out=v_r)
        score = np.divide(diff, v_r, out=v_r)
        changed = score > z
        changed &= np.isfinite(score)
        np.abs(b_o, out=b_o)
        b_o *= rel
        changed &= diff > b_o
        changed &= sig_r
        changed &= sig_o
        changed &= ok_r
        changed &= ok_o
    return changed


class AdaptiveWindow:
    """Window sums of each hop over each taxel's own window (see the module doc); not thread-safe."""

    def __init__(self, window_hops: int, min_hops: int, taxels: int, change_z: float,
                 change_rel: float, min_signal_counts: np.ndarray | float = 0.0) -> None:
        self.window_hops = int(window_hops)
        self.min_hops = int(max(1, min(min_hops, window_hops)))
        self.taxels = int(taxels)
        self.change_z = float(change_z)
        self.change_rel = float(change_rel)
        # the dynamic total-film RMS (counts) below which a window is not tested: the gate's
        self._min_signal = np.broadcast_to(np.asarray(min_signal_counts, float) ** 2, (self.taxels,))
        self.restarts = 0  # windows restarted at a change (all taxels, since the last reset)
        self._scratch: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        """An empty window: the next reading needs a full one."""
        # running sums over the last hops, a zero row first: the last L hops before row e sum
        # to run[e] - run[e - L]. Held in a buffer with room for more hops, rows [_lo, _lo + _rows): a
        # block's hops are added behind them, and only when the buffer is full are the rows still
        # needed moved to its front, rebased to the oldest (they stay small and exact: integers in
        # float64, so a difference of rows is the same whatever the base)
        self._buf = np.zeros((1, _K, self.taxels))
        self._lo = 0
        self._rows = 1
        self._length = np.zeros(self.taxels, dtype=np.int64)  # hops in each taxel's window
        self._restarted = np.zeros(self.taxels, dtype=bool)  # window started at a change

    @property
    def enabled(self) -> bool:
        return self.change_z > 0 and self.min_hops < self.window_hops

    def push(self, hop_sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Window sums ``(k, _K, taxels)`` after each of k new hops, and whether each may give a reading.

        A window may give a reading when it is full (W hops), or when it was
        restarted at a change and holds ``min_hops`` hops.
        """
        k = hop_sums.shape[0]
        h0 = self._rows - 1  # hops held
        need = h0 + 1 + k
        if self._lo + need > self._buf.shape[0]:  # no room behind: the rows held to the front, rebased
            held = self._buf[self._lo:self._lo + self._rows]
            buf = self._buf
            room = need + self.window_hops + 1
            if buf.shape[0] < room:  # room for this block and two windows' more hops: moved at most every
                buf = np.empty((room + self.window_hops + 1, _K, self.taxels))  # window's hops, no overlap
            np.subtract(held, held[0], out=buf[:self._rows])  # (numpy copies if they overlap)
            self._buf, self._lo = buf, 0
        run = self._buf[self._lo:self._lo + need]
        cumsum_rows(hop_sums, out=run[h0 + 1:], start=run[h0])  # integers in float64: exact
        out = np.empty((k, _K, self.taxels))
        ready = np.empty((k, self.taxels), dtype=bool)
        # each taxel's window is its own: a few hundred at a time, so the test's arrays stay in the cache
        per = taxels_at_a_time(k, _TAXELS_AT_A_TIME)
        for a in range(0, self.taxels, per):
            b = min(self.taxels, a + per)
            self._push_taxels(run[:, :, a:b], h0, slice(a, b), out[:, :, a:b], ready[:, a:b])
        kept = min(need, self.window_hops + 1)  # the rows a window can reach from the next hop
        self._lo += need - kept
        self._rows = kept
        return out, ready

    def _push_taxels(self, run: np.ndarray, h0: int, taxels: slice, out: np.ndarray, ready: np.ndarray) -> None:
        """``push`` for the taxels ``taxels`` (``run`` is theirs), into ``out`` and ``ready``."""
        k = out.shape[0]
        length = self._length[taxels]
        restarted = self._restarted[taxels]  # a view: restarts are written through
        min_signal = self._min_signal[taxels]
        j = 0
        while j < k:
            # the rest of the block as if no window restarted: each grows by a hop, up to W
            ends = h0 + j + np.arange(1, k - j + 1)
            lens = np.minimum(length[None] + np.arange(1, k - j + 1)[:, None], self.window_hops)
            window = _sums(run, ends, lens, out=out[j:])  # the rows after a restart are written again
            m = k - j  # hops taken as they are
            if self.enabled:
                recent = _sums(run, ends, np.minimum(lens, self.min_hops))
                older = np.subtract(window, recent, out=_scratch_like(self, window))
                changed = _changed_fast(recent.transpose(1, 0, 2), older.transpose(1, 0, 2),
                                        self.change_z, self.change_rel, min_signal)
                changed &= lens > self.min_hops
                hit = np.flatnonzero(changed.any(axis=1))
                if hit.size:
                    m = int(hit[0])
            ready[j:j + m] = _ready(lens[:m], restarted, self.window_hops, self.min_hops)
            if m == k - j:
                length = lens[-1]
                break
            # at hop j + m the windows that changed restart at their best split
            length = lens[m].copy()
            moved = np.flatnonzero(changed[m])
            length[moved] = self._best_split(run, int(ends[m]), length[moved], moved)
            restarted[moved] = True
            self.restarts += moved.size
            out[j + m] = _sums(run, ends[m:m + 1], length[None])[0]
            ready[j + m] = _ready(length[None], restarted, self.window_hops, self.min_hops)[0]
            j += m + 1
        self._length[taxels] = length

    def _best_split(self, run: np.ndarray, end: int, lens: np.ndarray, taxels: np.ndarray) -> np.ndarray:
        """The newest part's length (hops) at which each window's two parts differ most."""
        splits = np.arange(1, int(lens.max()))[:, None]  # (s, 1) hops in the newest part
        whole = (run[end][:, taxels] - run[end - lens, :, taxels].T)[:, None, :]  # (_K, 1, t)
        recent = (run[end][None, :, taxels] - run[end - splits[:, 0]][:, :, taxels]).transpose(1, 0, 2)
        _, score = _changed(recent, whole - recent, 0.0, 0.0)  # (s, t)
        score = np.where(splits < lens[None], score, -1.0)  # both parts hold a hop
        return splits[np.argmax(score, axis=0), 0]


def _ready(lens: np.ndarray, restarted: np.ndarray, window_hops: int, min_hops: int) -> np.ndarray:
    return (lens >= window_hops) | (restarted[None] & (lens >= min_hops))


def _scratch_like(owner: AdaptiveWindow, a: np.ndarray) -> np.ndarray:
    """A buffer of ``a``'s shape kept by ``owner`` between calls (its contents are not kept)."""
    buf = owner._scratch
    if buf is None or buf.size < a.size:
        buf = owner._scratch = np.empty(a.size)
    return buf[:a.size].reshape(a.shape)


def cumsum_rows(a: np.ndarray, out: np.ndarray | None = None, start: np.ndarray | None = None) -> np.ndarray:
    """Running sums of ``a`` along its first axis (from ``start``, if given), row by row.

    ``np.cumsum`` along the first axis of a wide array walks each column on its
    own (30 ms for 40 rows of 28672 columns, 50 times one add per row).
    """
    if out is None:
        out = np.empty(a.shape, dtype=np.result_type(a, 0.0 if start is None else start))
    if a.shape[0] == 0:
        return out
    if start is None:
        out[0] = a[0]
    else:
        np.add(start, a[0], out=out[0])
    for i in range(1, a.shape[0]):
        np.add(out[i - 1], a[i], out=out[i])
    return out


def running_max(a: np.ndarray) -> np.ndarray:
    """``np.maximum.accumulate(a, axis=0)``; row by row when the rows are long (the same numbers, faster:
    numpy accumulates along the first axis one column at a time)."""
    if a[0].size <= 256:
        return np.maximum.accumulate(a, axis=0)
    out = a.copy()
    for i in range(1, out.shape[0]):
        np.maximum(out[i], out[i - 1], out=out[i])
    return out


def running_sum(a: np.ndarray) -> np.ndarray:
    """``np.cumsum(a, axis=0, dtype=float)``; row by row (``cumsum_rows``) when the rows are long: the
    same additions in the same order, so the same numbers, faster."""
    if a.shape[0] == 0 or a[0].size <= 256:
        return np.cumsum(a, axis=0, dtype=np.float64)
    return cumsum_rows(a, out=np.empty(a.shape))


def _sums(run: np.ndarray, ends: np.ndarray, lens: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Sums over each taxel's last ``lens`` hops before run index ``ends``: ``(m, _K, taxels)`` (into ``out``).

    ``ends`` ``(m,)`` is one run index per row, consecutive, ``lens`` ``(m, taxels)``.
    """
    m = len(ends)
    e0 = int(ends[0])
    if (lens == lens[:, :1]).all():  # one length per hop: whole rows (the common case)
        starts = ends - lens[:, 0]
        s0 = int(starts[0])
        if (starts == s0 + np.arange(m)).all():  # a full window moving on: slices
            return np.subtract(run[e0:e0 + m], run[s0:s0 + m], out=out)
        if (starts == s0).all():  # windows growing from one start
            return np.subtract(run[e0:e0 + m], run[s0], out=out)
        return np.subtract(run[e0:e0 + m], run[starts], out=out)
    taxel = np.arange(run.shape[2])
    lo = run[ends[:, None] - lens, :, taxel[None, :]]  # (m, taxels, _K)
    return np.subtract(run[e0:e0 + m], lo.transpose(0, 2, 1), out=out)
