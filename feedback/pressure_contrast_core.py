"""The pressure contrast's arithmetic, hop by hop, compiled (numba): ``pressure_contrast.pressure_contrast``'s core.

feedback/pressure_contrast.py's docstring says what the reference is. Two calls
a block: ``contrast_inputs`` finds each hop's usable taxels, the stiff surface
left out of the fit (``stiff_surface``), whether the hop is fitted and whether
the reference's uniform pattern describes it (with the modulus it is looked up
at); the caller looks the pattern up (scipy's interpolation, in Python); then
``contrast_hops`` fits each hop by Tukey's biweight (feedback/biweight_core.py)
and writes its contrast, standard error and scale. Each hop is its own:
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

from feedback.biweight_core import SCALE_FLOOR, _fit_hop, _middle, _normal
from feedback.health_core import _BIG, _smallest

MIN_FIT_TAXELS = 16  # fewer taxels in contact: no reference (NaN contrast); fewer read: not on the pattern


def _given(dtype, ndim: int) -> types.Array:
    """An array argument read only (a caller's read-only array is taken as it is, a writable one too)."""
    return types.Array(dtype, ndim, "C", readonly=True)


_F1, _F2, _B1, _B2, _I2 = (_given(types.float64, 1), _given(types.float64, 2), _given(types.boolean, 1),
                           _given(types.boolean, 2), _given(types.int64, 2))
_F, _B, _I = types.float64, types.boolean, types.int64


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
    work = np.empty((5, taxels))
    near = np.empty(taxels)
    second = np.empty(taxels)
    x = np.empty((taxels, 0))  # the design (taxels, p) and its transpose, kept while the contact holds
    xt = np.empty((0, taxels))
    designed, designed_patterned, designed_usable = False, False, np.empty(taxels, np.bool_)
    for h in range(k):
        if not fit[h]:
            for t in range(taxels):
                contrast[h, t] = np.nan
                contrast_se[h, t] = np.nan
            scale[h] = np.nan
            continue
        patterned = on_pattern[h]
        same = designed and patterned == designed_patterned  # a held grasp: the last hop's design
        for t in range(taxels):
            if not same or usable[h, t] != designed_usable[t]:
                same = False
                break
        if not same:
            fixed = pat_fixed if patterned else rim_fixed
            f = fixed.shape[1]
            x = np.empty((taxels, f + 2))
            x[:, :f] = fixed
            _edges(usable[h], rows, cols, near, second)
            x[:, f] = near
            x[:, f + 1] = second
            xt = np.ascontiguousarray(x.T)
            designed, designed_patterned = True, patterned
            designed_usable[:] = usable[h]
        for t in range(taxels):
            y[t] = math.log(force[h, t]) if usable[h, t] else 0.0
            if patterned:
                y[t] -= looked_up[h, t]
        if patterned:
            _fit_hop(x, xt, y, inside[h], pat_u_t, pat_v_prod, pat_u_pair, pat_v_pair,
                     ridge, pat_cap, True, wedge, w, resid, work)
        else:
            _fit_hop(x, xt, y, inside[h], rim_u_t, rim_v_prod, rim_u_pair, rim_v_pair,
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
