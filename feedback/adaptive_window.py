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
        self.reset()

    def reset(self) -> None:
        """An empty window: the next reading needs a full one."""
        # running sums over the last hops, a zero row first: the last L hops before row e sum
        # to run[e] - run[e - L]; rebased to the oldest row kept, so they stay small and exact
        self._run = np.zeros((1, _K, self.taxels))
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
        h0 = self._run.shape[0] - 1  # hops held
        new = np.cumsum(hop_sums, axis=0)
        new += self._run[-1]
        run = np.concatenate([self._run, new])  # integers in float64: exact
        out = np.empty((k, _K, self.taxels))
        ready = np.empty((k, self.taxels), dtype=bool)
        length = self._length
        j = 0
        while j < k:
            # the rest of the block as if no window restarted: each grows by a hop, up to W
            ends = h0 + j + np.arange(1, k - j + 1)
            lens = np.minimum(length[None] + np.arange(1, k - j + 1)[:, None], self.window_hops)
            window = _sums(run, ends, lens)
            m = k - j  # hops taken as they are
            if self.enabled:
                recent = _sums(run, ends, np.minimum(lens, self.min_hops))
                changed, _ = _changed(recent.transpose(1, 0, 2), (window - recent).transpose(1, 0, 2),
                                      self.change_z, self.change_rel, self._min_signal)
                changed &= lens > self.min_hops
                hit = np.flatnonzero(changed.any(axis=1))
                if hit.size:
                    m = int(hit[0])
            out[j:j + m] = window[:m]
            ready[j:j + m] = self._ready(lens[:m])
            if m == k - j:
                length = lens[-1]
                break
            # at hop j + m the windows that changed restart at their best split
            length = lens[m].copy()
            moved = np.flatnonzero(changed[m])
            length[moved] = self._best_split(run, int(ends[m]), length[moved], moved)
            self._restarted[moved] = True
            self.restarts += moved.size
            out[j + m] = _sums(run, ends[m:m + 1], length[None])[0]
            ready[j + m] = self._ready(length[None])[0]
            j += m + 1
        self._length = length
        keep = run[-(self.window_hops + 1):]
        self._run = keep - keep[0]
        return out, ready

    def _ready(self, lens: np.ndarray) -> np.ndarray:
        return (lens >= self.window_hops) | (self._restarted[None] & (lens >= self.min_hops))

    def _best_split(self, run: np.ndarray, end: int, lens: np.ndarray, taxels: np.ndarray) -> np.ndarray:
        """The newest part's length (hops) at which each window's two parts differ most."""
        splits = np.arange(1, int(lens.max()))[:, None]  # (s, 1) hops in the newest part
        whole = (run[end][:, taxels] - run[end - lens, :, taxels].T)[:, None, :]  # (_K, 1, t)
        recent = (run[end][None, :, taxels] - run[end - splits[:, 0]][:, :, taxels]).transpose(1, 0, 2)
        _, score = _changed(recent, whole - recent, 0.0, 0.0)  # (s, t)
        score = np.where(splits < lens[None], score, -1.0)  # both parts hold a hop
        return splits[np.argmax(score, axis=0), 0]


def _sums(run: np.ndarray, ends: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Sums over each taxel's last ``lens`` hops before run index ``ends``: ``(m, _K, taxels)``.

    ``ends`` ``(m,)`` is one run index per row, ``lens`` ``(m, taxels)``.
    """
    if (lens == lens[:, :1]).all():  # one length per hop: whole rows (the common case)
        return run[ends] - run[ends - lens[:, 0]]
    taxel = np.arange(run.shape[2])
    lo = run[ends[:, None] - lens, :, taxel[None, :]]  # (m, taxels, _K)
    return run[ends] - lo.transpose(0, 2, 1)
