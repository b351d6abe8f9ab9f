"""Pressure contrast: each taxel's total force over what uniform tissue would give there, in that grasp.

On a 1 mm face the force ratio senses only the top fraction of a millimetre;
the total-force film reads the face pressure, which a stiff lump several
millimetres below the surface still raises over itself (docs/simulator.md,
"What each film senses"). This channel makes that visible without vibration:
a static grasp gives it.

Per hop, over the taxels in contact, ``log(total force)`` is fitted by a
reference of what uniform tissue gives on this face (docs/pipeline.md,
"Pressure contrast"):

- a level (the grasp force: every contrast is a ratio, so the grasp cancels);
- a plane along and across the jaw (a hinged jaw's wedge, a thickness
  gradient, a jaw tilted on the tissue);
- the jaw's rim: the first three rows from either end and the first three
  columns from either side, and the corners, each with its own factor (tissue beyond the jaw holds the squeezed tissue
  back, so the rim carries more than the middle, by how much depends on the
  thickness: fitted, not assumed);
- the tissue's edge inside the jaw: taxels next to, and two from, a taxel out
  of contact (a free edge bulges and carries less).

Taxels whose surface the force ratio reads stiff (``stiff_surface``: 1.6x the
read taxels' lower quartile) are left out of the fit. The fit is robust (Tukey's biweight, iteratively reweighted, scale from the
median absolute residual), so a lump that covers a part of the contact does
not raise its own reference. The contrast is the force over the reference;
its standard error (relative, a log's) combines the film's noise on that
taxel's force with the scatter of the inliers about the reference (how well
uniform tissue's pattern explains this grasp: the model-form term).

Vectorised over hops: one design matrix, normal equations per hop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_FIT_TAXELS = 16  # fewer taxels in contact: no reference (NaN contrast)
BIWEIGHT_C = 4.685  # Tukey's constant: 95 % efficiency on Gaussian residuals
ITERATIONS = 8
LOOSE_ITERATIONS = 3  # the first reweightings at the residuals' own scale (a robust start) ...
MODEL_SCALE = 0.03  # ... then at most this: the reference's misfit on uniform tissue (docs/pipeline.md)
SCALE_FLOOR = 1e-4  # the residual scale never below this (a perfect fit)
RIM_DEPTH = 3  # rows (columns) from the jaw's end (side) with a rim factor of their own
STIFF_SURFACE_CONTRAST = 1.6  # a taxel read this much stiffer than the contact's lower quartile: not uniform
DESIGNS_KEPT = 8  # contacts whose design is kept (a held grasp has one, a sliding jaw a few)
RIDGE = 1e-8  # keeps a column with no support (no tissue edge in the contact) from making it singular



@dataclass(frozen=True, eq=False)
class PressureContrast:
    """Per-taxel contrast of k hops, ``(k, rows, cols)``: force over the uniform-tissue reference (NaN
    without one), its standard error relative (a log's), and each hop's residual scale ``(k,)``."""

    contrast: np.ndarray
    contrast_se: np.ndarray
    scale: np.ndarray


class ContrastReference:
    """The fixed part of the reference's design for a ``rows x cols`` face (the per-hop tissue edge added)."""

    def __init__(self, rows: int, cols: int) -> None:
        self.shape = (rows, cols)
        i, j = np.arange(rows, dtype=float), np.arange(cols, dtype=float)
        # each fixed column is a row profile times a column profile: u (rows,) outer v (cols,)
        along = (i - (rows - 1) / 2.0) / max((rows - 1) / 2.0, 1.0)
        across = (j - (cols - 1) / 2.0) / max((cols - 1) / 2.0, 1.0)
        from_end, from_side = np.minimum(i, rows - 1 - i), np.minimum(j, cols - 1 - j)
        ones_r, ones_c = np.ones(rows), np.ones(cols)
        columns = [(ones_r, ones_c), (along, ones_c), (ones_r, across)]
        # the rim: a factor per row from either end and column from either side, at most a quarter of a
        # side, so that at least half of it is middle and a lump there cannot be taken for the rim's
        # profile (an 8-taxel side keeps two, a 16-taxel three)
        columns += [((from_end == d).astype(float), ones_c) for d in range(min(RIM_DEPTH, rows // 4))]
        columns += [(ones_r, (from_side == d).astype(float)) for d in range(min(RIM_DEPTH, cols // 4))]
        if rows > 2 and cols > 2:
            columns.append(((from_end == 0).astype(float), (from_side == 0).astype(float)))  # the corners
        self.parameters = len(columns) + 2
        self._fixed = np.stack([np.outer(u, v).ravel() for u, v in columns], axis=-1)
        # the normal equations' fixed block from the weights' row x column sums: every product of two fixed
        # columns is (u_a u_b) outer (v_a v_b), and few of those profiles differ
        u_prod, self._u_pair = _distinct_products([u for u, _ in columns])
        v_prod, self._v_pair = _distinct_products([v for _, v in columns])
        self._u_t, self._v_prod = np.ascontiguousarray(u_prod.T), v_prod  # (nu, rows), (cols, nv)
        self._cache: dict[bytes, np.ndarray] = {}

    def design(self, usable: np.ndarray) -> np.ndarray:
        """For one hop's contact ``(rows, cols)``: the design ``(taxels, parameters)``, the fixed columns and
        the tissue's edge inside the jaw; kept for the last few contacts (a held grasp has one)."""
        key = np.packbits(usable).tobytes()
        got = self._cache.get(key)
        if got is None:
            near = _dilate(~usable[None])[0] & usable  # next to a taxel out of contact (within the face)
            second = _dilate((~usable | near)[None])[0] & usable & ~near
            got = np.empty((usable.size, self.parameters))
            got[:, :-2] = self._fixed
            got[:, -2] = near.ravel()
            got[:, -1] = second.ravel()
            if len(self._cache) >= DESIGNS_KEPT:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = got
        return got

    @staticmethod
    def _edge_t(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x[:, -2:].T)  # (2, taxels)

    def normal(self, w: np.ndarray, x: np.ndarray, edge_t: np.ndarray | None = None) -> np.ndarray:
        """``(m, p, p)`` normal matrices X^T diag(w) X of weights ``w (m, taxels)`` on design ``x``
        (``edge_t``: ``x``'s two per-hop columns as rows, if already taken)."""
        m = w.shape[0]
        rows, cols = self.shape
        f = self.parameters - 2
        out = np.empty((m, self.parameters, self.parameters))
        w2 = w.reshape(m, rows, cols)
        sums = (self._u_t @ w2) @ self._v_prod  # (m, nu, nv): the weights' sums under each pair of profiles
        out[:, :f, :f] = sums[:, self._u_pair, self._v_pair]
        edge = (w[:, None, :] * (self._edge_t(x) if edge_t is None else edge_t)) @ x  # (m, 2, p): the per-hop columns' rows
        out[:, f:, :] = edge
        out[:, :f, f:] = edge[:, :, :f].transpose(0, 2, 1)
        return out


def _distinct_products(profiles: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The distinct elementwise products of every pair of ``profiles`` as columns, and for each pair (a, b)
    the column of its product."""
    distinct: list[np.ndarray] = []
    index = np.empty((len(profiles), len(profiles)), dtype=np.intp)
    for a, pa in enumerate(profiles):
        for b, pb in enumerate(profiles):
            prod = pa * pb
            for n, known in enumerate(distinct):
                if np.array_equal(known, prod):
                    index[a, b] = n
                    break
            else:
                index[a, b] = len(distinct)
                distinct.append(prod)
    return np.stack(distinct, axis=-1), index


def _dilate(mask: np.ndarray) -> np.ndarray:
    """8-neighbour dilation in each hop's plane (``(k, rows, cols)``); the face's border adds nothing."""
    rows, cols = mask.shape[1:]
    padded = np.pad(mask, ((0, 0), (1, 1), (1, 1)), constant_values=False)
    out = np.zeros_like(mask)
    for a in range(3):
        for b in range(3):
            out |= padded[:, a:a + rows, b:b + cols]
    return out


def surface_baseline_kpa(modulus_kpa: np.ndarray, usable: np.ndarray) -> np.ndarray:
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


def stiff_surface(modulus_kpa: np.ndarray, usable: np.ndarray, contrast: float = STIFF_SURFACE_CONTRAST
                  ) -> np.ndarray:
    """``(k, rows, cols)``: taxels whose surface the force ratio reads at least ``contrast`` times the
    read taxels' lower quartile in contact (``modulus_kpa``: NaN unread, +inf stiffer than measurable)."""
    if not np.isfinite(np.where(usable, modulus_kpa, np.nan)).any():
        return np.zeros(np.shape(modulus_kpa), dtype=bool)
    base = surface_baseline_kpa(modulus_kpa, usable)
    with np.errstate(invalid="ignore"):
        return usable & (np.nan_to_num(modulus_kpa, nan=0.0, posinf=np.inf) >= contrast * base[:, None, None])


def pressure_contrast(reference: ContrastReference, total_force_n: np.ndarray, contact: np.ndarray,
                      noise_n: np.ndarray | float, modulus_kpa: np.ndarray | None = None) -> PressureContrast:
    """The contrast of k hops' quasi-static total forces ``(k, rows, cols)`` where in ``contact``.

    ``noise_n``: the standard deviation of a taxel's hop force from the films' noise (N; a number or
    ``(rows, cols)``). ``modulus_kpa``: what the force ratio reads at the surface (NaN unread, +inf
    stiffer than measurable), if known: taxels whose surface reads stiff are left out of the reference
    (they are not uniform tissue by the ratio's own reading), so a large stiff surface inclusion cannot
    become the reference of the tissue around it.
    """
    force = np.asarray(total_force_n, dtype=float)
    k = force.shape[0]
    with np.errstate(invalid="ignore"):
        usable = np.asarray(contact, bool) & np.isfinite(force) & (force > 0)
    fit_out = None if modulus_kpa is None else stiff_surface(np.asarray(modulus_kpa, dtype=float), usable)
    n_used = usable.reshape(k, -1).sum(axis=1)
    fit = n_used >= max(MIN_FIT_TAXELS, 2 * reference.parameters)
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
    resid = np.empty_like(y)
    w = np.empty_like(y)
    # hops of one contact share one design: their normal equations are one matrix product
    if m == 1:  # a live block's one hop: one group (np.unique over rows costs more than the hop's fit)
        group_of = np.zeros(1, np.intp)
    else:
        keys = np.packbits(use.reshape(m, -1), axis=1)
        _, group_of = np.unique(keys, axis=0, return_inverse=True)
    for g in range(int(group_of.max()) + 1):
        members = np.flatnonzero(group_of.ravel() == g)
        resid[members], w[members] = _fit(reference, reference.design(use[members[0]]), y[members],
                                          inside[members])
    # the inliers' scatter about the reference (biweight-weighted), the model-form term
    inlier_sd = np.sqrt((w * resid * resid).sum(axis=1) / np.maximum(w.sum(axis=1), 1.0))
    inlier_sd = np.maximum(inlier_sd, SCALE_FLOOR)
    contrast = nan.copy()
    contrast[hops] = np.where(use, np.exp(resid).reshape(use.shape), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        noise_rel = np.asarray(noise_n, dtype=float) / np.where(use, force[hops], np.nan)
    se = nan.copy()
    se[hops] = np.sqrt(noise_rel * noise_rel + (inlier_sd * inlier_sd)[:, None, None])
    scales = np.full(k, np.nan)
    scales[hops] = inlier_sd
    return PressureContrast(contrast, se, scales)


def _fit(reference: ContrastReference, x: np.ndarray, y: np.ndarray, inside: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray]:
    """Biweight reweighted least squares of ``y (m, taxels)`` on one design ``x``: residuals and final weights."""
    w = inside.astype(float)
    ridge = RIDGE * np.eye(x.shape[1])
    edge_t = reference._edge_t(x)  # the same every iteration
    for iteration in range(ITERATIONS):
        normal = reference.normal(w, x, edge_t) + ridge
        beta = np.linalg.solve(normal, ((w * y) @ x)[:, :, None])[:, :, 0]
        resid = y - beta @ x.T
        scale = np.maximum(1.4826 * _median_where(np.abs(resid), inside), SCALE_FLOOR)
        if iteration >= LOOSE_ITERATIONS:  # then no looser than uniform tissue's own misfit
            scale = np.minimum(scale, MODEL_SCALE)
        u = resid / (BIWEIGHT_C * scale[:, None])
        w = np.where(inside & (np.abs(u) < 1.0), (1.0 - u * u) ** 2, 0.0)
    return resid, w


def _median_where(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row the median of ``values`` where ``mask`` (every row has some)."""
    flat = np.where(mask, values, np.inf)
    flat.sort(axis=1)
    n = mask.sum(axis=1)
    rows = np.arange(flat.shape[0])
    lo, hi = flat[rows, (n - 1) // 2], flat[rows, n // 2]
    return 0.5 * (lo + hi)
