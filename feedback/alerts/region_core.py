"""The region alerts' per-hop arithmetic, compiled (numba): which taxels are marked and which form regions.

``stiff_spot_hops`` is the stiff spot's (feedback/alerts/stiff_spot.py, its
docstring says what each step is): per hop the lower quartile of the contacted
readings, the surrounding's median below ``contrast_off`` times it, the marks
with their hysteresis over the hops, and the marked regions (8-neighbours, one
hop at a time) of at least ``min_taxels``. ``lump_hops`` is the buried lump's
marks (the contrast's log over its standard error, with hysteresis) and whether
a hop has a region of at least ``min_taxels`` that is not wholly on the outer
ring (feedback/alerts/buried_lump.py).

Why compiled: as numpy statements these cost about 80 and 30 Python and C calls
a block whatever its size, the same for the live window's one-hop blocks as for
40 hops (docs/pipeline.md, "The alerts compiled"); here one hop is one pass over
its taxels. Only the hops' arithmetic is here: the messages, the state machines
and the rare hops that describe a region stay in Python, and so does the sort of
each hop's readings (numpy's is several times faster than a compiled one on
4096 readings). Every step is a comparison or an add and multiply in the order
the numpy statement did them, so the results are the same bit for bit (tests/feedback/test_region_core.py
against the numpy statement, tests/feedback/alert_regions_reference.py).
Compiled at import from the signatures below (``cache=True``), as
feedback/health_core.py is; ``.ci/setup`` compiles both at install.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

# the inputs, any layout, read only (a mutable array converts): the pipeline's hop arrays may be read-only views
_F3 = types.Array(types.float64, 3, "A", readonly=True)
_F2 = types.Array(types.float64, 2, "A", readonly=True)
_B3 = types.Array(types.bool_, 3, "A", readonly=True)
_B2 = types.Array(types.bool_, 2, "A", readonly=True)
_OUT3 = types.Array(types.bool_, 3, "C")
_OUT1 = types.Array(types.bool_, 1, "C")


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _quantile_sorted(a: np.ndarray, n: int, q: float) -> float:
    """The ``q`` quantile (linear, numpy's) of the ``n`` smallest values of the ascending ``a``; NaN where
    ``n`` is 0."""
    if n <= 0:
        return np.nan
    pos = q * (n - 1)
    below = math.floor(pos)
    lo = a[below]
    hi = a[math.ceil(pos)]
    return lo + (pos - below) * (hi - lo)


@njit(cache=True, nogil=True, error_model="numpy")
def _regions_at_least(marked: np.ndarray, min_taxels: int, inner_only: bool, spots: np.ndarray,
                      stack: np.ndarray, member: np.ndarray) -> bool:
    """One hop's marked regions (8-neighbours) of at least ``min_taxels`` (and, ``inner_only``, with a
    taxel off the outer ring) into ``spots`` ``(rows, cols)``; whether there is one. ``stack``, ``member``:
    scratch of rows * cols."""
    rows, cols = marked.shape
    seen = np.zeros((rows, cols), dtype=np.bool_)
    found = False
    for r0 in range(rows):
        for c0 in range(cols):
            spots[r0, c0] = False
    for r0 in range(rows):
        for c0 in range(cols):
            if not marked[r0, c0] or seen[r0, c0]:
                continue
            seen[r0, c0] = True
            stack[0] = r0 * cols + c0
            top, size, inner = 1, 0, False
            while top > 0:  # the region of (r0, c0), depth first
                top -= 1
                p = stack[top]
                member[size] = p
                size += 1
                r, c = p // cols, p % cols
                if 0 < r < rows - 1 and 0 < c < cols - 1:
                    inner = True
                for dr in range(-1, 2):
                    rr = r + dr
                    if rr < 0 or rr >= rows:
                        continue
                    for dc in range(-1, 2):
                        cc = c + dc
                        if cc < 0 or cc >= cols or not marked[rr, cc] or seen[rr, cc]:
                            continue
                        seen[rr, cc] = True
                        stack[top] = rr * cols + cc
                        top += 1
            if size >= min_taxels and (inner or not inner_only):
                found = True
                for j in range(size):
                    spots[member[j] // cols, member[j] % cols] = True
    return found


_SPOT_SIGNATURE = types.Tuple((types.Array(types.float64, 1, "C"), _OUT3, _OUT3, _OUT1))(
    _F3, _F3, _B3, _F2, _B2, types.float64, types.float64, types.int64, types.int64)


@njit(_SPOT_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def stiff_spot_hops(value, lower, usable, ascending, prev, contrast_on, contrast_off, min_surround, min_taxels):
    """(background ``(k,)``, marked, spots ``(k, rows, cols)``, has a spot ``(k,)``) of the k hops.

    ``value``, ``lower``, ``usable``: ``stiff_spot.readings``; ``ascending`` ``(k, rows * cols)``: each
    hop's usable values ascending, then the others (numpy's sort, several times faster than a compiled
    one on 4096 readings); ``prev``: the marks of the hop before the first (not changed).
    """
    k, rows, cols = value.shape
    background = np.empty(k)
    marked = np.empty((k, rows, cols), dtype=np.bool_)
    spots = np.empty((k, rows, cols), dtype=np.bool_)
    has = np.empty(k, dtype=np.bool_)
    stack = np.empty(rows * cols, dtype=np.int64)
    member = np.empty(rows * cols, dtype=np.int64)
    before = prev.copy()
    for i in range(k):
        n = 0
        for r in range(rows):
            for c in range(cols):
                n += usable[i, r, c]
        buf = ascending[i]
        # candidates: at least contrast_off times the lower quartile; the surround is the others, the
        # smallest n_surround of the usable values
        threshold = contrast_off * _quantile_sorted(buf, n, 0.25)
        n_surround = 0
        for r in range(rows):
            for c in range(cols):
                if usable[i, r, c] and not value[i, r, c] >= threshold:
                    n_surround += 1
        b = _quantile_sorted(buf, n_surround, 0.5)
        background[i] = b
        enough = n_surround >= min_surround and b > 0
        on_at, keep_at = contrast_on * b, contrast_off * b
        for r in range(rows):
            for c in range(cols):
                u = usable[i, r, c] and enough
                m = u and lower[i, r, c] >= on_at or (u and value[i, r, c] >= keep_at and before[r, c])
                marked[i, r, c] = m
                before[r, c] = m
        has[i] = _regions_at_least(marked[i], min_taxels, False, spots[i], stack, member)
    return background, marked, spots, has


_LUMP_SIGNATURE = types.Tuple((_OUT3, _OUT1))(_F3, _F3, _B2, types.float64, types.float64, types.int64)


@njit(_LUMP_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def lump_hops(excess, se, prev, z_on, z_off, min_taxels):
    """(marked ``(k, rows, cols)``, has a region of at least ``min_taxels`` off the outer ring ``(k,)``).

    ``excess``: the contrast's log; ``se``: its standard error; ``prev``: the marks of the hop before the
    first (not changed).
    """
    k, rows, cols = excess.shape
    marked = np.empty((k, rows, cols), dtype=np.bool_)
    has = np.empty(k, dtype=np.bool_)
    spots = np.empty((rows, cols), dtype=np.bool_)
    stack = np.empty(rows * cols, dtype=np.int64)
    member = np.empty(rows * cols, dtype=np.int64)
    before = prev.copy()
    for i in range(k):
        any_marked = False
        for r in range(rows):
            for c in range(cols):
                x, s = excess[i, r, c], se[i, r, c]
                m = x >= z_on * s or (x >= z_off * s and before[r, c])
                marked[i, r, c] = m
                before[r, c] = m
                any_marked = any_marked or m
        has[i] = any_marked and _regions_at_least(marked[i], min_taxels, True, spots, stack, member)
    return marked, has
