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

Taxels whose surface the force ratio reads stiff (``stiff_surface``) are left
out of the fit. The fit is robust (Tukey's biweight, iteratively reweighted, scale from the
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
STIFF_SURFACE_CONTRAST = 1.6  # a taxel read this much stiffer than the contact's median: not in the reference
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
        i = np.arange(rows, dtype=float)[:, None] * np.ones((1, cols))
        j = np.ones((rows, 1)) * np.arange(cols, dtype=float)[None, :]
        x = (i - (rows - 1) / 2.0) / max((rows - 1) / 2.0, 1.0)
        y = (j - (cols - 1) / 2.0) / max((cols - 1) / 2.0, 1.0)
        # the rim: a factor per distance from the nearest end (rows) and side (cols), up to RIM_DEPTH
        from_end = np.minimum(i, rows - 1 - i)
        from_side = np.minimum(j, cols - 1 - j)
        fixed = [np.ones((rows, cols)), x, y]
        # at most a quarter of a side from each end, so that at least half of it is middle: a lump
        # there cannot be taken for the rim's profile (an 8-taxel side keeps two, a 16-taxel three)
        for d in range(min(RIM_DEPTH, rows // 4)):
            fixed.append(from_end == d)
        for d in range(min(RIM_DEPTH, cols // 4)):
            fixed.append(from_side == d)
        if rows > 2 and cols > 2:
            fixed.append((from_end == 0) & (from_side == 0))  # the corners
        self._fixed = np.stack([np.asarray(c, dtype=float) for c in fixed], axis=-1).reshape(rows * cols, -1)
        self.parameters = self._fixed.shape[1] + 2

    def design(self, usable: np.ndarray) -> np.ndarray:
        """``(k, taxels, parameters)``: the fixed columns and, per hop, the tissue's edge inside the jaw."""
        k = usable.shape[0]
        rows, cols = self.shape
        near = _dilate(~usable) & usable  # next to a taxel out of contact (within the face)
        second = _dilate(~usable | near) & usable & ~near
        design = np.empty((k, rows * cols, self.parameters))
        design[:, :, :-2] = self._fixed
        design[:, :, -2] = near.reshape(k, -1)
        design[:, :, -1] = second.reshape(k, -1)
        return design


def _dilate(mask: np.ndarray) -> np.ndarray:
    """8-neighbour dilation in each hop's plane (``(k, rows, cols)``); the face's border adds nothing."""
    rows, cols = mask.shape[1:]
    padded = np.pad(mask, ((0, 0), (1, 1), (1, 1)), constant_values=False)
    out = np.zeros_like(mask)
    for a in range(3):
        for b in range(3):
            out |= padded[:, a:a + rows, b:b + cols]
    return out


def stiff_surface(modulus_kpa: np.ndarray, usable: np.ndarray, contrast: float = STIFF_SURFACE_CONTRAST
                  ) -> np.ndarray:
    """``(k, rows, cols)``: taxels whose surface the force ratio reads at least ``contrast`` times the
    median of the read taxels in contact (``modulus_kpa``: NaN unread, +inf stiffer than measurable)."""
    m = np.where(usable, modulus_kpa, np.nan)
    finite = np.isfinite(m)
    if not finite.any():
        return np.zeros(m.shape, dtype=bool)
    flat = np.where(finite, m, np.inf).reshape(m.shape[0], -1)
    n = finite.reshape(m.shape[0], -1).sum(axis=1)
    flat.sort(axis=1)
    rows = np.arange(flat.shape[0])
    with np.errstate(invalid="ignore"):
        median = np.where(n > 0, 0.5 * (flat[rows, np.maximum(n - 1, 0) // 2] + flat[rows, n // 2]), np.nan)
        return usable & (np.nan_to_num(modulus_kpa, nan=0.0, posinf=np.inf) >= contrast * median[:, None, None])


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
    design = reference.design(use)
    y = np.log(np.where(use, force[hops], 1.0)).reshape(m, -1)
    inside = use.reshape(m, -1)
    if fit_out is not None:
        inside = inside & ~fit_out[hops].reshape(m, -1)
        short = inside.sum(axis=1) < reference.parameters + 2  # the stiff surface is nearly all of it: keep all
        inside[short] = use.reshape(m, -1)[short]
    w = inside.astype(float)
    ridge = RIDGE * np.eye(reference.parameters)
    for iteration in range(ITERATIONS):
        wx = design * w[:, :, None]
        normal = np.einsum("ktp,ktq->kpq", wx, design) + ridge
        beta = np.linalg.solve(normal, np.einsum("ktp,kt->kp", wx, y)[:, :, None])[:, :, 0]
        resid = y - np.einsum("ktp,kp->kt", design, beta)
        scale = np.maximum(1.4826 * _median_where(np.abs(resid), inside), SCALE_FLOOR)
        if iteration >= LOOSE_ITERATIONS:  # then no looser than uniform tissue's own misfit
            scale = np.minimum(scale, MODEL_SCALE)
        u = resid / (BIWEIGHT_C * scale[:, None])
        w = np.where(inside & (np.abs(u) < 1.0), (1.0 - u * u) ** 2, 0.0)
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


def _median_where(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row the median of ``values`` where ``mask`` (every row has some)."""
    flat = np.where(mask, values, np.inf)
    flat.sort(axis=1)
    n = mask.sum(axis=1)
    rows = np.arange(flat.shape[0])
    lo, hi = flat[rows, (n - 1) // 2], flat[rows, n // 2]
    return 0.5 * (lo + hi)
