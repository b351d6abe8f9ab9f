"""The pressure contrast's robust fit as numpy array operations over a group's hops: the statement that
feedback/pressure_contrast_core.py replaced, kept as the tests' reference (and bench_contrast's baseline).

``reference_fit`` is ``feedback.pressure_contrast._fit`` as it was; ``numpy_fit()`` makes
``pressure_contrast`` run on it (a context manager), so that a whole stream can be compared.
"""

from __future__ import annotations

import contextlib

import numpy as np

import feedback.pressure_contrast as pc
from feedback.pressure_contrast import RIDGE, ContrastReference, _median_where
from feedback.pressure_contrast_core import BIWEIGHT_C, ITERATIONS, LOOSE_ITERATIONS, SCALE_FLOOR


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


def reference_fit(reference: ContrastReference, x: np.ndarray, y: np.ndarray, inside: np.ndarray,
                  iterations: int = ITERATIONS, biweight_c: float = BIWEIGHT_C, capped: bool = True
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Biweight reweighted least squares of ``y (m, taxels)`` on one design ``x``: residuals and final weights
    (``iterations``, ``biweight_c`` and ``capped`` only for the tests' deliberately broken variants)."""
    w = inside.astype(float)
    ridge = RIDGE * np.eye(x.shape[1])
    bent = reference.pattern is not None
    offset = np.zeros_like(y)
    dense = dense_t(reference, x)
    for iteration in range(iterations):
        nm = normal(reference, w, x, dense) + ridge
        beta = np.linalg.solve(nm, ((w * (y - offset)) @ x)[:, :, None])[:, :, 0]
        resid = y - offset - beta @ x.T
        scale = np.maximum(1.4826 * _median_where(np.abs(resid), inside), SCALE_FLOOR)
        if capped and iteration >= LOOSE_ITERATIONS:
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


@contextlib.contextmanager
def numpy_fit(fit=reference_fit):
    """Within the block, ``feedback.pressure_contrast.pressure_contrast`` fits by ``fit`` (the numpy statement)."""
    compiled = pc._fit  # noqa: SLF001
    pc._fit = fit  # noqa: SLF001
    try:
        yield
    finally:
        pc._fit = compiled  # noqa: SLF001
