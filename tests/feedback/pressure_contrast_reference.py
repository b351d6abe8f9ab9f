"""The pressure contrast as numpy array operations over a block's hops: the statement that
feedback/pressure_contrast_core.py replaced, kept as the tests' reference (and bench_contrast's baseline).

``reference_contrast`` is ``feedback.pressure_contrast.pressure_contrast`` as it was (hops of one contact
grouped, their normal equations one matrix product, ``np.linalg.solve``), ``reference_fit`` its robust fit
(with knobs for the tests' deliberately broken variants), ``reference_stiff_surface`` and
``reference_surface_baseline_kpa`` the stiff surface's statement.
"""

from __future__ import annotations

import numpy as np

from feedback.biweight_core import BIWEIGHT_C, ITERATIONS, LOOSE_ITERATIONS, SCALE_FLOOR
from feedback.pressure_contrast import (
    MIN_FIT_TAXELS,
    RIDGE,
    STIFF_SURFACE_CONTRAST,
    ContrastReference,
    PressureContrast,
)


def dense_t(reference: ContrastReference, x: np.ndarray) -> np.ndarray:
    """``x``'s columns past the separable ones, as rows ``(p - f, taxels)``: the same every iteration."""
    return np.ascontiguousarray(x[:, reference._separable:].T)  # noqa: SLF001


def normal(reference: ContrastReference, w: np.ndarray, x: np.ndarray, dense: np.ndarray) -> np.ndarray:
    """``(m, p, p)`` normal matrices X^T diag(w) X of weights ``w (m, taxels)`` on design ``x``."""
    m = w.shape[0]
    rows, cols = reference.shape
    f = reference._separable  # noqa: SLF001
    out = np.empty((m, reference.parameters, reference.parameters))
    w2 = w.reshape(m, rows, cols)
    sums = (reference._u_t @ w2) @ reference._v_prod  # noqa: SLF001 - (m, nu, nv)
    out[:, :f, :f] = sums[:, reference._u_pair, reference._v_pair]  # noqa: SLF001
    d = (w[:, None, :] * dense) @ x  # (m, p - f, p)
    out[:, f:, :] = d
    out[:, :f, f:] = d[:, :, :f].transpose(0, 2, 1)
    return out


def reference_surface_baseline_kpa(modulus_kpa: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """``(k,)``: the lower quartile of what the force ratio reads where ``usable`` (NaN unread excluded):
    the tissue around, even when a stiff band takes most of the readings (as the stiff spot's baseline)."""
    m = np.where(usable, modulus_kpa, np.nan)
    finite = np.isfinite(m)
    flat = np.where(finite, m, np.inf).reshape(m.shape[0], -1)
    n = finite.reshape(m.shape[0], -1).sum(axis=1)
    flat.sort(axis=1)
    rows = np.arange(flat.shape[0])
    pos = 0.25 * np.maximum(n - 1, 0)
    lo, hi = flat[rows, np.floor(pos).astype(int)], flat[rows, np.ceil(pos).astype(int)]
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, lo + (pos - np.floor(pos)) * (hi - lo), np.nan)


def reference_stiff_surface(modulus_kpa: np.ndarray, usable: np.ndarray, contrast: float = STIFF_SURFACE_CONTRAST
                  ) -> np.ndarray:
    """``(k, rows, cols)``: taxels whose surface the force ratio reads at least ``contrast`` times the
    read taxels' lower quartile in contact (``modulus_kpa``: NaN unread, +inf stiffer than measurable)."""
    if not np.isfinite(np.where(usable, modulus_kpa, np.nan)).any():
        return np.zeros(np.shape(modulus_kpa), dtype=bool)
    base = reference_surface_baseline_kpa(modulus_kpa, usable)
    with np.errstate(invalid="ignore"):
        return usable & (np.nan_to_num(modulus_kpa, nan=0.0, posinf=np.inf) >= contrast * base[:, None, None])


def reference_contrast(reference: ContrastReference, total_force_n: np.ndarray, contact: np.ndarray,
                      noise_n: np.ndarray | float, modulus_kpa: np.ndarray | None = None,
                      thickness_mm: np.ndarray | None = None, fit=None) -> PressureContrast:
    """``feedback.pressure_contrast.pressure_contrast`` (its docstring says what the arguments are) as numpy
    array operations; ``fit``: the robust fit, ``reference_fit`` unless a test's variant."""
    fit_hops = reference_fit if fit is None else fit
    force = np.asarray(total_force_n, dtype=float)
    k = force.shape[0]
    with np.errstate(invalid="ignore"):
        usable = np.asarray(contact, bool) & np.isfinite(force) & (force > 0)
    fit_out = None if modulus_kpa is None else reference_stiff_surface(np.asarray(modulus_kpa, dtype=float), usable)
    n_used = usable.reshape(k, -1).sum(axis=1)
    most = reference.parameters if reference.partial is None else max(reference.parameters,
                                                                      reference.partial.parameters)
    fit = n_used >= max(MIN_FIT_TAXELS, 2 * most)
    nan = np.full(force.shape, np.nan)
    if not fit.any():
        return PressureContrast(nan, nan.copy(), np.full(k, np.nan))
    hops = np.flatnonzero(fit)
    use = usable[hops]
    m = len(hops)
    y = np.log(np.where(use, force[hops], 1.0)).reshape(m, -1)
    inside = use.reshape(m, -1)
    if fit_out is not None:
        inside = inside & ~fit_out[hops].reshape(m, -1)
        short = inside.sum(axis=1) < reference.parameters + 2  # the stiff surface is nearly all of it: keep all
        inside[short] = use.reshape(m, -1)[short]
    model_sd = np.full((m, force[0].size), float(np.max(reference.partial.model_sd if reference.partial
                                                         else reference.model_sd)))
    on_pattern = _on_pattern(reference, use, inside, modulus_kpa, thickness_mm, hops)
    if on_pattern is not None:
        looked_up, where = on_pattern
        y[where] -= looked_up.reshape(len(where), -1)
        model_sd[where] = reference.model_sd.ravel()
    resid = np.empty_like(y)
    w = np.empty_like(y)
    # hops of one contact (and reference) share one design: their normal equations are one matrix product
    patterned = np.zeros(m, dtype=bool)
    if on_pattern is not None:
        patterned[on_pattern[1]] = True
    if m == 1:  # a live block's one hop: one group (np.unique over rows costs more than the hop's fit)
        group_of = np.zeros(1, np.intp)
    else:
        keys = np.concatenate([np.packbits(use.reshape(m, -1), axis=1), patterned[:, None].astype(np.uint8)],
                              axis=1)
        _, group_of = np.unique(keys, axis=0, return_inverse=True)
    for g in range(int(group_of.max()) + 1):
        members = np.flatnonzero(group_of.ravel() == g)
        ref = reference if reference.partial is None or patterned[members[0]] else reference.partial
        resid[members], w[members] = fit_hops(ref, ref.design(use[members[0]]), y[members], inside[members])
    # the inliers' scatter about the reference (biweight-weighted), the model-form term
    inlier_sd = np.sqrt((w * resid * resid).sum(axis=1) / np.maximum(w.sum(axis=1), 1.0))
    inlier_sd = np.maximum(inlier_sd, SCALE_FLOOR)
    contrast = nan.copy()
    contrast[hops] = np.where(use, np.exp(resid).reshape(use.shape), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        noise_rel = np.asarray(noise_n, dtype=float) / np.where(use, force[hops], np.nan)
    se = nan.copy()
    model = np.maximum(inlier_sd[:, None], model_sd).reshape(use.shape)  # never below the reference's misfit
    se[hops] = np.sqrt(noise_rel * noise_rel + model * model)
    scales = np.full(k, np.nan)
    scales[hops] = inlier_sd
    return PressureContrast(contrast, se, scales)


def _on_pattern(reference: ContrastReference, use, inside, modulus_kpa, thickness_mm, hops):
    """For the hops the reference's pattern describes (the whole face on tissue, the thickness measured,
    the surface read): the pattern looked up at their thickness and modulus ``(n, rows, cols)`` and their
    indices among the fitted hops; None if there are none."""
    if reference.pattern is None or modulus_kpa is None or thickness_mm is None:
        return None
    m = len(hops)
    t = np.asarray(thickness_mm, dtype=float)[hops]
    read = np.where(inside.reshape(use.shape), np.asarray(modulus_kpa, dtype=float)[hops], np.nan)
    read = np.where(np.isfinite(read) & (read > 0), read, np.nan).reshape(m, -1)
    finite = np.isfinite(read)
    counts = finite.sum(axis=1)
    e = np.full(m, np.nan)
    if (counts > 0).any():
        e[counts > 0] = _median_where(read[counts > 0], finite[counts > 0])
    where = np.flatnonzero(use.reshape(m, -1).all(axis=1) & np.isfinite(t) & (t > 0) & np.isfinite(e)
                           & (counts >= MIN_FIT_TAXELS))
    if not len(where):
        return None
    return reference.pattern.shape_at(t[where], e[where]), where


def reference_fit(reference: ContrastReference, x: np.ndarray, y: np.ndarray, inside: np.ndarray,
                  iterations: int = ITERATIONS, biweight_c: float = BIWEIGHT_C, capped: bool = True
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Biweight reweighted least squares of ``y (m, taxels)`` on one design ``x``: residuals and final weights.

    On a pattern, the plane carries its own curvature: a thickness gradient g changes the squeeze's
    strain as 1/(1 + g x / T), whose log is the plane's u plus u^2 / 2, u the plane beyond the sheets'
    own (the pattern holds the jaw's wedge, measured on it, so what is left of the plane is the tissue's).
    ``iterations``, ``biweight_c`` and ``capped``: only for the tests' deliberately broken variants."""
    w = inside.astype(float)
    ridge = RIDGE * np.eye(x.shape[1])
    bent = reference.pattern is not None
    offset = np.zeros_like(y)
    dense = dense_t(reference, x)  # the same every iteration
    for iteration in range(iterations):
        nm = normal(reference, w, x, dense) + ridge
        beta = np.linalg.solve(nm, ((w * (y - offset)) @ x)[:, :, None])[:, :, 0]
        resid = y - offset - beta @ x.T
        scale = np.maximum(1.4826 * _median_where(np.abs(resid), inside), SCALE_FLOOR)
        if capped and iteration >= LOOSE_ITERATIONS:  # then no looser than uniform tissue's own misfit
            scale = np.minimum(scale, reference.scale_cap)
        u = resid / (biweight_c * scale[:, None])
        w = np.where(inside & (np.abs(u) < 1.0), (1.0 - u * u) ** 2, 0.0)
        if bent:
            wedge = reference.pattern.plane
            plane = (beta[:, 1:2] - wedge[0]) * x[None, :, 1] + (beta[:, 2:3] - wedge[1]) * x[None, :, 2]
            offset = 0.5 * plane * plane
    if bent:
        resid = y - offset - beta @ x.T
    return resid, w


def _median_where(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row the median of ``values`` where ``mask`` (every row has some)."""
    flat = np.where(mask, values, np.inf)
    flat.sort(axis=1)
    n = mask.sum(axis=1)
    rows = np.arange(flat.shape[0])
    lo, hi = flat[rows, (n - 1) // 2], flat[rows, n // 2]
    return 0.5 * (lo + hi)
