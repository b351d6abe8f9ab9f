"""The pressure contrast's robust fit, one hop, compiled (numba): Tukey's biweight, iteratively reweighted.

Per iteration: the normal equations X^T W X (their separable block from the
weights' row x column sums under each pair of profiles, the tissue-edge columns
taxel by taxel), a solve by LU with partial pivoting, the residuals, their
scale from the median absolute residual over the fitted taxels (the same order
statistics as sorting them, bit for bit), the new weights. Called hop by hop
by feedback/pressure_contrast_core.py (the stage; its docstring says why
compiled); the numpy statement it replaced is the tests' reference
(tests/feedback/pressure_contrast_reference.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from feedback.health_core import _smallest

BIWEIGHT_C = 4.685  # Tukey's constant: 95 % efficiency on Gaussian residuals
ITERATIONS = 8
LOOSE_ITERATIONS = 3  # the first reweightings at the residuals' own scale (a robust start), then capped
SCALE_FLOOR = 1e-4  # the residual scale never below this (a perfect fit)
MAD_TO_SD = 1.4826  # a Gaussian's standard deviation over its median absolute deviation


@njit(cache=True, nogil=True, error_model="numpy")
def _solve(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a^-1 b`` by LU with partial pivoting (``a`` and ``b`` overwritten); a zero pivot gives inf/NaN
    as numpy's arithmetic would, never an exception."""
    p = a.shape[0]
    for k in range(p):
        piv = k
        big = abs(a[k, k])
        for i in range(k + 1, p):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                piv = i
        if piv != k:
            for j in range(p):
                a[k, j], a[piv, j] = a[piv, j], a[k, j]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, p):
            f = a[i, k] / a[k, k]
            if f != 0.0:
                for j in range(k + 1, p):
                    a[i, j] -= f * a[k, j]
                b[i] -= f * b[k]
    for k in range(p - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, p):
            s -= a[k, j] * out[j]
        out[k] = s / a[k, k]


@njit(cache=True, nogil=True, error_model="numpy")
def _middle(values: np.ndarray, n: int) -> float:
    """The median of the first ``n`` values (no NaN; reordered): the mean of the middle pair, the same order
    statistics as sorting them, bit for bit."""
    lower = _smallest(values, n, (n - 1) // 2)
    if n % 2:
        return 0.5 * (lower + lower)
    upper = values[n // 2]  # the smallest of those above the lower middle, which quickselect left after it
    for t in range(n // 2 + 1, n):
        if values[t] < upper:
            upper = values[t]
    return 0.5 * (lower + upper)


@njit(cache=True, nogil=True, error_model="numpy")
def _median_inside(values: np.ndarray, inside: np.ndarray, scratch: np.ndarray) -> float:
    """The median of ``values`` where ``inside`` (some are), as ``pressure_contrast`` took it by sorting;
    with NaN among them, numpy's sort order exactly (the taxels left out as +inf, NaN last)."""
    n = 0
    nan = False
    for t in range(values.size):
        if inside[t]:
            scratch[n] = values[t]
            nan |= math.isnan(values[t])
            n += 1
    if nan:
        flat = np.where(inside, values, np.inf)
        flat.sort()
        return 0.5 * (flat[(n - 1) // 2] + flat[n // 2])
    return _middle(scratch, n)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _fitted(beta: np.ndarray, xt: np.ndarray, out: np.ndarray) -> None:
    """``out (taxels,) = x beta``, each taxel's sum over the columns in order (``xt``: ``x`` transposed)."""
    out[:] = 0.0
    for c in range(xt.shape[0]):
        b = beta[c]
        for t in range(xt.shape[1]):
            out[t] += b * xt[c, t]


@njit(cache=True, nogil=True, error_model="numpy")
def _profile_sums(v: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, row_sums: np.ndarray, sums: np.ndarray
                  ) -> None:
    """``sums (nu, nv)``: ``sum_ij u[i] v_ij w[j]`` of a hop's values ``v (taxels,)`` under each row profile
    ``u_t (nu, rows)`` and column profile ``v_prod (cols, nv)`` (``row_sums (nu, cols)`` scratch). Each
    sum runs in order into accumulators that do not depend on each other; a zero profile entry is skipped
    (the values are finite: it would add +-0)."""
    nu, rows = u_t.shape
    cols, nv = v_prod.shape
    row_sums[:, :] = 0.0
    for a in range(nu):
        for i in range(rows):
            ua = u_t[a, i]
            if ua == 0.0:  # a rim's profile is zero but at its rows
                continue
            for j in range(cols):
                row_sums[a, j] += ua * v[i * cols + j]
    sums[:, :] = 0.0
    for a in range(nu):
        for j in range(cols):
            r = row_sums[a, j]
            for b in range(nv):
                sums[a, b] += r * v_prod[j, b]


@njit(cache=True, nogil=True, error_model="numpy")
def _normal(w: np.ndarray, x: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, u_pair: np.ndarray,
            v_pair: np.ndarray, row_sums: np.ndarray, sums: np.ndarray, out: np.ndarray) -> None:
    """``out (p, p) = X^T diag(w) X`` of one hop's weights ``w (taxels,)``: the separable block from the
    weights' sums under each pair of profiles (every product of two separable columns is (u_a u_b) outer
    (v_a v_b)), the dense columns (the tissue's edge) taxel by taxel against every column."""
    p = x.shape[1]
    f = u_pair.shape[0]
    _profile_sums(w, u_t, v_prod, row_sums, sums)
    for a in range(f):
        for b in range(f):
            out[a, b] = sums[u_pair[a, b], v_pair[a, b]]
    out[f:, :] = 0.0
    for t in range(x.shape[0]):
        wt = w[t]
        for d in range(f, p):
            wd = wt * x[t, d]
            if wd == 0.0:  # off the tissue's edge, or weighed out (finite: it would add +-0)
                continue
            for c in range(p):
                out[d, c] += wd * x[t, c]
    for d in range(f, p):
        for c in range(f):
            out[c, d] = out[d, c]


@njit(cache=True, nogil=True, error_model="numpy")
def _rhs(r: np.ndarray, x: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, u_pair: np.ndarray,
         v_pair: np.ndarray, row_sums: np.ndarray, sums: np.ndarray, out: np.ndarray) -> None:
    """``out (p,) = X^T r`` of one hop's weighted values ``r (taxels,)``: a separable column a is the level's
    pair (a, 0), its own profiles (the level's are ones); the dense columns taxel by taxel."""
    f = u_pair.shape[0]
    _profile_sums(r, u_t, v_prod, row_sums, sums)
    for a in range(f):
        out[a] = sums[u_pair[a, 0], v_pair[a, 0]]
    for d in range(f, x.shape[1]):
        s = 0.0
        for t in range(x.shape[0]):
            if x[t, d] != 0.0:
                s += r[t] * x[t, d]
        out[d] = s


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_hop(x: np.ndarray, xt: np.ndarray, y: np.ndarray, inside: np.ndarray, u_t: np.ndarray,
             v_prod: np.ndarray, u_pair: np.ndarray, v_pair: np.ndarray, ridge: float, scale_cap: float,
             bent: bool, wedge: np.ndarray, w: np.ndarray, resid: np.ndarray, work: np.ndarray) -> None:
    """One hop's biweight fit of ``y (taxels,)`` on the design ``x (taxels, p)`` (``xt`` its transpose) over
    the taxels ``inside``: its residuals and final weights into ``resid`` and ``w``.

    The first ``f = len(u_pair)`` columns of ``x`` are separable, ``u outer v``: their normal block is
    ``sum_ij u_a u_b w v_a v_b``, the weights' sums under the distinct profile products ``u_t (nu, rows)``
    and ``v_prod (cols, nv)`` (``u_pair``, ``v_pair``: each pair's). ``bent``: on a pattern, whose ``wedge``
    (2,) is the plane the pattern already holds, the plane beyond it carries its curvature: a thickness
    gradient g changes the squeeze's strain as 1/(1 + g x / T), whose log is the plane's u plus u^2 / 2.
    ``work (5, taxels)`` scratch."""
    taxels, p = x.shape
    offset, absolute, fitted, scratch, weighted = work[0], work[1], work[2], work[3], work[4]
    beta = np.empty(p)
    normal = np.empty((p, p))
    rhs = np.empty(p)
    row_sums = np.empty((u_t.shape[0], v_prod.shape[0]))
    sums = np.empty((u_t.shape[0], v_prod.shape[1]))
    for t in range(taxels):
        w[t] = 1.0 if inside[t] else 0.0
        offset[t] = 0.0
    for iteration in range(ITERATIONS):
        _normal(w, x, u_t, v_prod, u_pair, v_pair, row_sums, sums, normal)
        for t in range(taxels):
            weighted[t] = w[t] * (y[t] - offset[t])
        _rhs(weighted, x, u_t, v_prod, u_pair, v_pair, row_sums, sums, rhs)
        for c in range(p):
            normal[c, c] += ridge
        _solve(normal, rhs, beta)
        _fitted(beta, xt, fitted)
        for t in range(taxels):
            resid[t] = y[t] - offset[t] - fitted[t]
            absolute[t] = abs(resid[t])
        scale = max(MAD_TO_SD * _median_inside(absolute, inside, scratch), SCALE_FLOOR)
        if iteration >= LOOSE_ITERATIONS:  # then no looser than uniform tissue's own misfit
            scale = min(scale, scale_cap)
        for t in range(taxels):
            u = resid[t] / (BIWEIGHT_C * scale)
            w[t] = (1.0 - u * u) ** 2 if inside[t] and abs(u) < 1.0 else 0.0
        if bent:
            for t in range(taxels):
                plane = (beta[1] - wedge[0]) * x[t, 1] + (beta[2] - wedge[1]) * x[t, 2]
                offset[t] = 0.5 * plane * plane
    if bent:
        _fitted(beta, xt, fitted)
        for t in range(taxels):
            resid[t] = y[t] - offset[t] - fitted[t]
