"""The region alerts' marks and regions as numpy statements: what ``feedback.alerts.region_core`` is tested against.

The numpy implementation the stiff spot and the buried lump ran before their
per-hop arithmetic was compiled (feedback/alerts/stiff_spot.py and
buried_lump.py at the parent of the commit that added
feedback/alerts/region_core.py), kept only as a reference for the tests: the
same steps in the same order, vectorised over the hops of a block, the regions
labelled by ``scipy.ndimage.label``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

_IN_PLANE = np.zeros((3, 3, 3), dtype=bool)
_IN_PLANE[1] = True  # 8-connectivity within a hop, none across hops


def _quantile_where(values: np.ndarray, mask: np.ndarray, q: float) -> np.ndarray:
    """Per hop the ``q`` quantile (linear) of ``values`` where ``mask`` (NaN where none), ``(k, rows, cols)``."""
    k = values.shape[0]
    flat = np.where(mask, values, np.inf).reshape(k, -1)
    flat.sort(axis=1)  # the masked-out values last
    return _quantile_sorted(flat, mask.reshape(k, -1).sum(axis=1), q)


def _quantile_sorted(flat: np.ndarray, n: np.ndarray, q: float) -> np.ndarray:
    """Per row the ``q`` quantile (linear) of the ``n`` smallest of ``flat`` (sorted rows; NaN where n = 0)."""
    if flat.shape[0] <= 2:  # a live block's hop or two: row by row, the same arithmetic in Python floats
        out = np.empty(flat.shape[0])
        for r, count in enumerate(n.tolist()):
            if count <= 0:
                out[r] = math.nan
                continue
            pos = q * (count - 1)
            below = math.floor(pos)
            lo, hi = float(flat[r, below]), float(flat[r, math.ceil(pos)])
            out[r] = lo + (pos - below) * (hi - lo)
        return out
    pos = q * np.maximum(n - 1, 0)
    below = np.floor(pos).astype(int)
    rows = np.arange(flat.shape[0])
    lo = flat[rows, below]
    hi = flat[rows, np.ceil(pos).astype(int)]
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, lo + (pos - below) * (hi - lo), np.nan)


def _hysteresis(on: np.ndarray, keep: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """``marked[i] = on[i] | (keep[i] & marked[i - 1])`` over the hops (``marked[-1]`` = ``prev``), at once.

    A taxel is marked at hop i when some hop j <= i turned it on (``prev``: one
    before the first) and it was kept at every hop after j up to i.
    """
    k = on.shape[0]
    # long rows, or few hops (a live block's one): hop by hop (numpy accumulates along the first axis a
    # column at a time; for a hop or two the loop is fewer numpy calls)
    if on[0].size > 256 or k <= 2:
        marked = np.empty_like(on)
        for i in range(k):
            np.logical_and(keep[i], prev, out=marked[i])
            marked[i] |= on[i]
            prev = marked[i]
        return marked
    row = np.arange(-1, k).reshape(-1, *([1] * (on.ndim - 1)))
    on_at = np.maximum.accumulate(np.where(np.concatenate([prev[None], on]), row, -2), axis=0)
    dropped_at = np.maximum.accumulate(np.where(np.concatenate([np.zeros_like(prev[None]), ~keep]), row, -2),
                                       axis=0)
    return ((on_at > -2) & (dropped_at <= on_at))[1:]


def stiff_spot_hops(value, lower, usable, prev, contrast_on, contrast_off, min_surround, min_taxels):
    """``region_core.stiff_spot_hops`` as the numpy statement: (background, marked, spots, has a spot)."""
    k = value.shape[0]
    flat = np.where(usable, value, np.inf).reshape(k, -1)
    flat.sort(axis=1)  # each hop's usable values, ascending, then the others
    first = _quantile_sorted(flat, usable.reshape(k, -1).sum(axis=1), 0.25)
    with np.errstate(invalid="ignore"):
        candidate = usable & (value >= contrast_off * first[:, None, None])
    surround = usable & ~candidate
    n_surround = surround.reshape(k, -1).sum(axis=1)
    # the surround is the usable values below the candidates' threshold: the smallest n_surround
    background = _quantile_sorted(flat, n_surround, 0.5)
    enough = (n_surround >= min_surround) & (background > 0)
    with np.errstate(invalid="ignore"):
        on = usable & (lower >= contrast_on * background[:, None, None]) & enough[:, None, None]
        keep = usable & (value >= contrast_off * background[:, None, None]) & enough[:, None, None]
    marked = _hysteresis(on, keep, prev)  # a marked taxel stays marked down to contrast_off
    if marked.any():
        labels, _ = ndimage.label(marked, structure=_IN_PLANE)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        spots = sizes[labels] >= min_taxels
    else:
        spots = marked
    return background, marked, spots, spots.any(axis=(1, 2))


def lump_hops(excess, se, prev, z_on, z_off, min_taxels):
    """``region_core.lump_hops`` as the numpy statement: (marked, has a region of at least ``min_taxels``
    not wholly on the outer ring)."""
    with np.errstate(invalid="ignore"):
        on = excess >= z_on * se
        keep = excess >= z_off * se
    marked = _hysteresis(on, keep, prev)
    big_at = np.zeros(marked.shape[0], dtype=bool)
    if marked.any():
        labels, _ = ndimage.label(marked, structure=_IN_PLANE)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        big = sizes >= min_taxels
        inner = np.bincount(labels[:, 1:-1, 1:-1].ravel(), minlength=len(sizes)) > 0
        big &= inner
        big[0] = False
        big_at = big[labels].any(axis=(1, 2))
    return marked, big_at
