"""The pressure contrast's arithmetic, hop by hop, compiled (numba): ``pressure_contrast.pressure_contrast``'s core.

feedback/pressure_contrast.py's docstring says what the reference is. Two calls
a block: ``contrast_inputs`` finds each hop's usable taxels, the stiff surface
left out of the fit (``stiff_surface``), whether the hop is fitted and whether
the reference's uniform pattern describes it (with the modulus it is looked up
at); the caller looks the pattern up (scipy's interpolation, in Python); then
``contrast_hops`` fits each hop by Tukey's biweight, iteratively reweighted
(per iteration the normal equations X^T W X, their separable block from the
weights' row x column sums under each pair of profiles and the tissue-edge
columns taxel by taxel, a solve by LU with partial pivoting, the residuals,
their scale from the median absolute residual over the fitted taxels, the new
weights) and writes its contrast, standard error and scale. Each hop is its own:
a hop's numbers do not depend on the block it is in.

Why compiled: the same work as numpy array operations cost about 540 Python and
C calls per call of the stage whatever the number of hops, and the live
window's blocks close one hop each (docs/pipeline.md, "The pressure contrast
compiled"). Compiled at import (``cache=True``, as feedback/health_core.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from feedback.health_core import _BIG, _smallest

BIWEIGHT_C = 4.685  # Tukey's constant: 95 % efficiency on Gaussian residuals
ITERATIONS = 8
LOOSE_ITERATIONS = 3  # the first reweightings at the residuals' own scale (a robust start), then capped
SCALE_FLOOR = 1e-4  # the residual scale never below this (a perfect fit)
MAD_TO_SD = 1.4826  # a Gaussian's standard deviation over its median absolute deviation
MIN_FIT_TAXELS = 16  # fewer taxels in contact: no reference (NaN contrast); fewer read: not on the pattern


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


def _given(dtype, ndim: int) -> types.Array:
    """An array argument read only (a caller's read-only array is taken as it is, a writable one too)."""
    return types.Array(dtype, ndim, "C", readonly=True)


_F1, _F2, _B1, _B2, _I2 = (_given(types.float64, 1), _given(types.float64, 2), _given(types.boolean, 1),
                           _given(types.boolean, 2), _given(types.int64, 2))
_F, _B, _I = types.float64, types.boolean, types.int64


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


@njit(types.void(_F2, _F2, _F2, _F2, _I2, _I2, types.float64[:, :, ::1]), cache=True, nogil=True,
      error_model="numpy")
def normal_matrices(w: np.ndarray, x: np.ndarray, u_t: np.ndarray, v_prod: np.ndarray, u_pair: np.ndarray,
                    v_pair: np.ndarray, out: np.ndarray) -> None:
    """``out (m, p, p)``: the normal matrices X^T diag(w) X of weights ``w (m, taxels)`` on the design ``x``
    (``_fit_hop``'s, one hop at a time)."""
    row_sums = np.empty((u_t.shape[0], v_prod.shape[0]))
    sums = np.empty((u_t.shape[0], v_prod.shape[1]))
    for h in range(w.shape[0]):
        _normal(w[h], x, u_t, v_prod, u_pair, v_pair, row_sums, sums, out[h])


@njit(cache=True, nogil=True, error_model="numpy")
def _edges(usable: np.ndarray, rows: int, cols: int, near: np.ndarray, second: np.ndarray) -> None:
    """The tissue's edge inside the jaw (``ContrastReference.design``'s last two columns): usable taxels next
    to one out of contact (8 neighbours within the face), and those next to one of them but not in it."""
    for pass_ in range(2):
        for i in range(rows):
            for j in range(cols):
                t = i * cols + j
                hit = False
                if usable[t] and not (pass_ == 1 and near[t] > 0.0):
                    for a in range(max(i - 1, 0), min(i + 2, rows)):
                        for b in range(max(j - 1, 0), min(j + 2, cols)):
                            o = a * cols + b
                            hit |= not usable[o] or (pass_ == 1 and near[o] > 0.0)
                if pass_ == 0:
                    near[t] = 1.0 if hit else 0.0
                else:
                    second[t] = 1.0 if hit else 0.0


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
    ``work (4, taxels)`` scratch."""
    taxels, p = x.shape
    offset, absolute, fitted, scratch = work[0], work[1], work[2], work[3]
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
        rhs[:] = 0.0
        for t in range(taxels):
            if w[t] == 0.0:
                continue
            r = w[t] * (y[t] - offset[t])
            for c in range(p):
                rhs[c] += r * x[t, c]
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


@njit(cache=True, nogil=True, error_model="numpy")
def _lower_quartile(values: np.ndarray, n: int) -> float:
    """``surface_baseline_kpa``'s lower quartile of the first ``n`` values (finite; reordered): the order
    statistics either side of 0.25 (n - 1), interpolated, NaN if none."""
    if n == 0:
        return np.nan
    pos = 0.25 * max(n - 1, 0)
    below = math.floor(pos)
    lo = _smallest(values, n, below)
    hi = lo
    if math.ceil(pos) > below:  # the smallest of those above, which quickselect left after it
        hi = values[below + 1]
        for t in range(below + 2, n):
            if values[t] < hi:
                hi = values[t]
    return lo + (pos - below) * (hi - lo)


@njit(cache=True, nogil=True, error_model="numpy")
def _baseline(modulus: np.ndarray, usable: np.ndarray, scratch: np.ndarray) -> float:
    """One hop's lower quartile of the modulus read (finite) where ``usable``."""
    n = 0
    for t in range(modulus.size):
        if usable[t] and math.isfinite(modulus[t]):
            scratch[n] = modulus[t]
            n += 1
    return _lower_quartile(scratch, n)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _stiff(modulus: float, usable: bool, threshold: float) -> bool:
    """A taxel read at least ``threshold`` (NaN unread: 0, -inf: numpy's most negative), in contact."""
    if not usable or math.isnan(threshold):
        return False
    value = 0.0 if math.isnan(modulus) else (-_BIG if modulus == -np.inf else modulus)
    return value >= threshold


@njit(types.void(_F2, _B2, _F, types.float64[::1], types.boolean[:, ::1]), cache=True, nogil=True,
      error_model="numpy")
def stiff_surface_hops(modulus: np.ndarray, usable: np.ndarray, contrast: float, baseline: np.ndarray,
                       stiff: np.ndarray) -> None:
    """``pressure_contrast.stiff_surface`` of k hops ``(k, taxels)``: each hop's ``baseline`` (k,) and the
    taxels read at least ``contrast`` times it in contact."""
    scratch = np.empty(modulus.shape[1])
    for h in range(modulus.shape[0]):
        baseline[h] = _baseline(modulus[h], usable[h], scratch)
        threshold = contrast * baseline[h]
        for t in range(modulus.shape[1]):
            stiff[h, t] = _stiff(modulus[h, t], usable[h, t], threshold)


@njit(types.void(_F2, _B2, _F2, _B, _F1, _B, _I, _I, _F, types.boolean[:, ::1], types.boolean[:, ::1],
                 types.boolean[::1], types.boolean[::1], types.float64[::1]), cache=True, nogil=True,
      error_model="numpy")
def contrast_inputs(force: np.ndarray, contact: np.ndarray, modulus: np.ndarray, read: bool,
                    thickness: np.ndarray, patterned: bool, fit_taxels: int, short_below: int,
                    stiff_contrast: float, usable: np.ndarray, inside: np.ndarray, fit: np.ndarray,
                    on_pattern: np.ndarray, looked_up_at: np.ndarray) -> None:
    """Per hop of ``force``, ``contact`` ``(k, taxels)``: the ``usable`` taxels (in contact, a positive
    force), those ``inside`` the fit (the stiff surface left out where the ratio is ``read``, unless that
    leaves fewer than ``short_below``), whether it is ``fit`` (at least ``fit_taxels`` usable), and, if the
    reference is ``patterned`` and the thickness ``(k,)`` measured, whether the pattern describes it (the
    whole face on tissue, at least MIN_FIT_TAXELS read) and the modulus it is looked up at (the median of
    the read taxels inside)."""
    k, taxels = force.shape
    scratch = np.empty(taxels)
    for h in range(k):
        n = 0
        for t in range(taxels):
            f = force[h, t]
            usable[h, t] = contact[h, t] and math.isfinite(f) and f > 0
            n += usable[h, t]
        fit[h] = n >= fit_taxels
        on_pattern[h] = False
        looked_up_at[h] = np.nan
        n_in = 0
        if read:
            threshold = stiff_contrast * _baseline(modulus[h], usable[h], scratch)
            for t in range(taxels):
                inside[h, t] = usable[h, t] and not _stiff(modulus[h, t], usable[h, t], threshold)
                n_in += inside[h, t]
        if not read or n_in < short_below:  # the stiff surface is nearly all of it: keep all
            for t in range(taxels):
                inside[h, t] = usable[h, t]
        if not (fit[h] and patterned and read and n == taxels and math.isfinite(thickness[h])
                and thickness[h] > 0):
            continue
        count = 0
        for t in range(taxels):
            e = modulus[h, t]
            if inside[h, t] and math.isfinite(e) and e > 0:
                scratch[count] = e
                count += 1
        if count >= MIN_FIT_TAXELS:
            looked_up_at[h] = _middle(scratch, count)
            on_pattern[h] = math.isfinite(looked_up_at[h])


_REF = (_F2, _F2, _F2, _I2, _I2, _F)  # a reference's fixed columns, profile products, their pairs, scale cap


@njit(types.void(_F2, _B2, _B2, _B1, _B1, _F2, _F1, _I, _I, *_REF, _F, *_REF, _F1, _F1, _F,
                 types.float64[:, ::1], types.float64[:, ::1], types.float64[::1]),
      cache=True, nogil=True, error_model="numpy")
def contrast_hops(force, usable, inside, fit, on_pattern, looked_up, noise, rows, cols,
                  rim_fixed, rim_u_t, rim_v_prod, rim_u_pair, rim_v_pair, rim_cap, rim_sd,
                  pat_fixed, pat_u_t, pat_v_prod, pat_u_pair, pat_v_pair, pat_cap, pat_sd, wedge, ridge,
                  contrast, contrast_se, scale):
    """Each hop's contrast, standard error ``(k, taxels)`` and scale ``(k,)`` from ``contrast_inputs``'
    ``usable``, ``inside``, ``fit``, ``on_pattern`` and the pattern ``looked_up`` at each hop on it
    (``(k, taxels)``, rows of the others unread). A hop on the pattern is fitted by ``pat_*`` (a level and a
    plane on top of it, model misfit ``pat_sd (taxels,)``), every other by ``rim_*`` (the rim fitted, misfit
    ``rim_sd``); ``noise (taxels,)``: a taxel's force noise (N)."""
    k, taxels = force.shape
    w = np.empty(taxels)
    resid = np.empty(taxels)
    y = np.empty(taxels)
    work = np.empty((4, taxels))
    near = np.empty(taxels)
    second = np.empty(taxels)
    for h in range(k):
        if not fit[h]:
            for t in range(taxels):
                contrast[h, t] = np.nan
                contrast_se[h, t] = np.nan
            scale[h] = np.nan
            continue
        patterned = on_pattern[h]
        fixed = pat_fixed if patterned else rim_fixed
        f = fixed.shape[1]
        x = np.empty((taxels, f + 2))
        x[:, :f] = fixed
        _edges(usable[h], rows, cols, near, second)
        x[:, f] = near
        x[:, f + 1] = second
        for t in range(taxels):
            y[t] = math.log(force[h, t]) if usable[h, t] else 0.0
            if patterned:
                y[t] -= looked_up[h, t]
        if patterned:
            _fit_hop(x, np.ascontiguousarray(x.T), y, inside[h], pat_u_t, pat_v_prod, pat_u_pair, pat_v_pair,
                     ridge, pat_cap, True, wedge, w, resid, work)
        else:
            _fit_hop(x, np.ascontiguousarray(x.T), y, inside[h], rim_u_t, rim_v_prod, rim_u_pair, rim_v_pair,
                     ridge, rim_cap, False, wedge, w, resid, work)
        # the inliers' scatter about the reference (biweight-weighted), the model-form term
        num = 0.0
        den = 0.0
        for t in range(taxels):
            num += w[t] * resid[t] * resid[t]
            den += w[t]
        inlier_sd = max(math.sqrt(num / max(den, 1.0)), SCALE_FLOOR)
        scale[h] = inlier_sd
        for t in range(taxels):
            if usable[h, t]:
                contrast[h, t] = math.exp(resid[t])
                noise_rel = noise[t] / force[h, t]
                model = max(inlier_sd, pat_sd[t] if patterned else rim_sd)  # never below the reference's misfit
                contrast_se[h, t] = math.sqrt(noise_rel * noise_rel + model * model)
            else:
                contrast[h, t] = np.nan
                contrast_se[h, t] = np.nan
