"""The pressure contrast's robust reference fit, hop by hop, compiled (numba): ``pressure_contrast._fit``'s core.

One call fits every hop of a group (hops of one contact share one design ``x``)
by Tukey's biweight, iteratively reweighted (feedback/pressure_contrast.py's
docstring says what the reference is): per hop and iteration the normal
equations X^T W X (their separable block from the weights' row x column sums
under each pair of profiles, the tissue-edge columns taxel by taxel), a solve
by LU with partial pivoting, the residuals, their scale from the median
absolute residual over the fitted taxels, and the new weights. Hops are
independent: a hop's fit does not depend on the block it is in.

Why compiled: the same iterations as numpy array operations cost about 400
numpy calls per call of the stage whatever the number of hops, and the live
window's blocks close one hop each (docs/pipeline.md, "The pressure contrast
compiled"). Compiled at import (``cache=True``, as feedback/health_core.py).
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
def _median_inside(values: np.ndarray, inside: np.ndarray, scratch: np.ndarray) -> float:
    """``pressure_contrast``'s median of ``values`` where ``inside`` (some are): the mean of the middle pair,
    the same order statistics as sorting them, bit for bit; with NaN among them, numpy's sort order (the
    taxels left out as +inf, NaN last)."""
    n = 0
    nan = False
    for t in range(values.size):
        if inside[t]:
            scratch[n] = values[t]
            nan |= math.isnan(values[t])
            n += 1
    if nan:  # the reference's arithmetic exactly: sort with the left-out taxels as +inf
        flat = np.where(inside, values, np.inf)
        flat.sort()
        return 0.5 * (flat[(n - 1) // 2] + flat[n // 2])
    lower = _smallest(scratch, n, (n - 1) // 2)
    if n % 2:
        return 0.5 * (lower + lower)
    upper = scratch[n // 2]  # the smallest of those above the lower middle, which quickselect left after it
    for t in range(n // 2 + 1, n):
        if scratch[t] < upper:
            upper = scratch[t]
    return 0.5 * (lower + upper)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _fitted(beta: np.ndarray, xt: np.ndarray, out: np.ndarray) -> None:
    """``out (taxels,) = x beta``, each taxel's sum over the columns in order (``xt``: ``x`` transposed)."""
    out[:] = 0.0
    for c in range(xt.shape[0]):
        b = beta[c]
        for t in range(xt.shape[1]):
            out[t] += b * xt[c, t]


_F2, _B2, _I2 = "float64[:, ::1]", "boolean[:, ::1]", "int64[:, ::1]"


@njit(cache=True, nogil=True, error_model="numpy")
def _normal(w: np.ndarray, x: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, u_pair: np.ndarray,
            v_pair: np.ndarray, row_sums: np.ndarray, sums: np.ndarray, out: np.ndarray) -> None:
    """``out (p, p) = X^T diag(w) X`` of one hop's weights ``w (taxels,)``: the separable block from the
    weights' sums under each pair of profiles (``row_sums (nu, cols)``, ``sums (nu, nv)`` scratch), the
    dense columns (the tissue's edge) taxel by taxel against every column."""
    p = x.shape[1]
    f = u_pair.shape[0]
    nu, rows = u_t.shape
    cols, nv = v_prod.shape
    # every sum below runs over the taxels in order, into accumulators that do not depend on each other; a
    # term that is zero is skipped (the weights and the design are finite: it would add +-0 to the sum)
    row_sums[:, :] = 0.0
    for a in range(nu):
        for i in range(rows):
            ua = u_t[a, i]
            if ua == 0.0:  # a rim's profile is zero but at its rows: adding +-0 changes no sum
                continue
            for j in range(cols):
                row_sums[a, j] += ua * w[i * cols + j]
    sums[:, :] = 0.0
    for a in range(nu):
        for j in range(cols):
            r = row_sums[a, j]
            for b in range(nv):
                sums[a, b] += r * v_prod[j, b]
    for a in range(f):
        for b in range(f):
            out[a, b] = sums[u_pair[a, b], v_pair[a, b]]
    out[f:, :] = 0.0
    for t in range(x.shape[0]):
        wt = w[t]
        for d in range(f, p):
            wd = wt * x[t, d]
            if wd == 0.0:  # off the tissue's edge, or weighed out
                continue
            for c in range(p):
                out[d, c] += wd * x[t, c]
    for d in range(f, p):
        for c in range(f):
            out[c, d] = out[d, c]


@njit(f"void({_F2}, {_F2}, {_F2}, {_F2}, {_I2}, {_I2}, float64[:, :, ::1])", cache=True, nogil=True,
      error_model="numpy")
def normal_matrices(w: np.ndarray, x: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, u_pair: np.ndarray,
                    v_pair: np.ndarray, out: np.ndarray) -> None:
    """``out (m, p, p)``: the normal matrices X^T diag(w) X of weights ``w (m, taxels)`` on the design ``x``
    (``biweight_fit``'s, one hop at a time)."""
    row_sums = np.empty((u_t.shape[0], v_prod.shape[0]))
    sums = np.empty((u_t.shape[0], v_prod.shape[1]))
    for h in range(w.shape[0]):
        _normal(w[h], x, u_t, v_prod, u_pair, v_pair, row_sums, sums, out[h])


# the one signature, compiled at import (a stream's first hop does not wait for it) and cached
_SIGNATURE = f"void({_F2}, {_F2}, {_B2}, {_F2}, {_F2}, {_I2}, {_I2}, float64, float64, float64[::1], {_F2}, {_F2})"


@njit(_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def biweight_fit(x: np.ndarray, y: np.ndarray, inside: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray,
                 u_pair: np.ndarray, v_pair: np.ndarray, ridge: float, scale_cap: float, wedge: np.ndarray,
                 resid_out: np.ndarray, w_out: np.ndarray) -> None:
    """Each hop's biweight fit of ``y (m, taxels)`` on the design ``x (taxels, p)`` over the taxels ``inside``:
    its residuals and final weights into ``resid_out`` and ``w_out`` ``(m, taxels)``.

    The first ``f = len(u_pair)`` columns of ``x`` are separable, ``u outer v``: their normal block is
    ``sum_ij u_a u_b w v_a v_b``, the weights' sums under the distinct profile products ``u_t (nu, rows)``
    and ``v_prod (cols, nv)`` (``u_pair``, ``v_pair``: each pair's). ``wedge``: on a pattern, the plane the
    pattern already holds (2,), and the plane beyond it carries its curvature (``pressure_contrast._fit``);
    empty without one."""
    m, taxels = y.shape
    p = x.shape[1]
    bent = wedge.size == 2
    w = np.empty(taxels)
    resid = np.empty(taxels)
    offset = np.zeros(taxels)
    beta = np.empty(p)
    normal = np.empty((p, p))
    rhs = np.empty(p)
    row_sums = np.empty((u_t.shape[0], v_prod.shape[0]))
    sums = np.empty((u_t.shape[0], v_prod.shape[1]))
    absolute = np.empty(taxels)
    fitted = np.empty(taxels)
    xt = np.ascontiguousarray(x.T)
    scratch = np.empty(taxels)
    for h in range(m):
        for t in range(taxels):
            w[t] = 1.0 if inside[h, t] else 0.0
            offset[t] = 0.0
        for iteration in range(ITERATIONS):
            _normal(w, x, u_t, v_prod, u_pair, v_pair, row_sums, sums, normal)
            rhs[:] = 0.0
            for t in range(taxels):
                if w[t] == 0.0:
                    continue
                r = w[t] * (y[h, t] - offset[t])
                for c in range(p):
                    rhs[c] += r * x[t, c]
            for c in range(p):
                normal[c, c] += ridge
            _solve(normal, rhs, beta)
            _fitted(beta, xt, fitted)
            for t in range(taxels):
                resid[t] = y[h, t] - offset[t] - fitted[t]
                absolute[t] = abs(resid[t])
            scale = max(MAD_TO_SD * _median_inside(absolute, inside[h], scratch), SCALE_FLOOR)
            if iteration >= LOOSE_ITERATIONS:  # then no looser than uniform tissue's own misfit
                scale = min(scale, scale_cap)
            for t in range(taxels):
                u = resid[t] / (BIWEIGHT_C * scale)
                w[t] = (1.0 - u * u) ** 2 if inside[h, t] and abs(u) < 1.0 else 0.0
            if bent:
                for t in range(taxels):
                    plane = (beta[1] - wedge[0]) * x[t, 1] + (beta[2] - wedge[1]) * x[t, 2]
                    offset[t] = 0.5 * plane * plane
        if bent:
            _fitted(beta, xt, fitted)
            for t in range(taxels):
                resid[t] = y[h, t] - offset[t] - fitted[t]
        for t in range(taxels):
            resid_out[h, t] = resid[t]
            w_out[h, t] = w[t]
