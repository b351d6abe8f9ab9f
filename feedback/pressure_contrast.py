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

Hop by hop, compiled (feedback/pressure_contrast_core.py); the numpy statement it replaced is the tests'
reference (tests/feedback/pressure_contrast_reference.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback import pressure_contrast_core
from feedback.pressure_contrast_core import MIN_FIT_TAXELS
from feedback.uniform_pattern import UniformPattern

FITTED_RIM_MISFIT = 0.03  # after the fit's robust start, its scale at most this (log): the fitted rim's misfit
PATTERN_SCALE_FLOOR = 0.005  # on a pattern, the biweight's scale is capped no lower than this (77 sheets: 0.56 % most)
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
    """The fixed part of the reference's design for a ``rows x cols`` face (the per-hop tissue edge added).

    With a ``pattern`` (``feedback.uniform_pattern``: uniform tissue's shape measured at calibration on
    this device, by thickness and modulus) a hop whose whole face is on tissue, whose thickness is
    measured and whose surface the ratio reads is fitted by a level and a plane on top of the pattern
    looked up there; every other hop (and every hop without a pattern) by a level, a plane and a factor
    per rim row and column (``partial``, the rim fitted each hop). ``model_sd`` is the reference's own
    misfit on uniform tissue (log; per taxel on a pattern): it floors the contrast's standard error.
    """

    def __init__(self, rows: int, cols: int, pattern: UniformPattern | None = None) -> None:
        self.shape = (rows, cols)
        if pattern is not None and pattern.shape != (rows, cols):
            raise InvalidValueError(f"a {pattern.shape[0]}x{pattern.shape[1]} uniform pattern cannot be the "
                                    f"reference of a {rows}x{cols} face")
        self.pattern = pattern
        self.note = ""  # what the reference is and why (``contrast_reference_for``)
        self.model_sd = FITTED_RIM_MISFIT if pattern is None else pattern.misfit
        # the biweight's scale after its robust start: the misfit, never below PATTERN_SCALE_FLOOR
        self.scale_cap = FITTED_RIM_MISFIT if pattern is None else max(float(np.median(pattern.misfit)),
                                                                       PATTERN_SCALE_FLOOR)
        # hops the pattern does not describe (the tissue's edge in the jaw, no thickness or modulus read)
        self.partial = None if pattern is None else ContrastReference(rows, cols)
        i, j = np.arange(rows, dtype=float), np.arange(cols, dtype=float)
        # each fixed column is a row profile times a column profile: u (rows,) outer v (cols,)
        along = (i - (rows - 1) / 2.0) / max((rows - 1) / 2.0, 1.0)
        across = (j - (cols - 1) / 2.0) / max((cols - 1) / 2.0, 1.0)
        from_end, from_side = np.minimum(i, rows - 1 - i), np.minimum(j, cols - 1 - j)
        ones_r, ones_c = np.ones(rows), np.ones(cols)
        columns = [(ones_r, ones_c), (along, ones_c), (ones_r, across)]
        if pattern is None:
            # the rim: a factor per row from either end and column from either side, at most a quarter of a
            # side, so that at least half of it is middle and a lump there cannot be taken for the rim's
            # profile (an 8-taxel side keeps two, a 16-taxel three)
            columns += [((from_end == d).astype(float), ones_c) for d in range(min(RIM_DEPTH, rows // 4))]
            columns += [(ones_r, (from_side == d).astype(float)) for d in range(min(RIM_DEPTH, cols // 4))]
            if rows > 2 and cols > 2:
                columns.append(((from_end == 0).astype(float), (from_side == 0).astype(float)))  # the corners
            shapes = np.zeros((rows * cols, 0))
        else:
            shapes = np.zeros((rows * cols, 0))  # the pattern is looked up, not fitted
        self._separable = len(columns)
        self.parameters = len(columns) + shapes.shape[1] + 2
        self._fixed = np.concatenate([np.stack([np.outer(u, v).ravel() for u, v in columns], axis=-1), shapes],
                                     axis=-1)
        # the normal equations' separable block from the weights' row x column sums: every product of two
        # separable columns is (u_a u_b) outer (v_a v_b), and few of those profiles differ
        u_prod, self._u_pair = _distinct_products([u for u, _ in columns])
        v_prod, self._v_pair = _distinct_products([v for _, v in columns])
        self._u_t, self._v_prod = np.ascontiguousarray(u_prod.T), v_prod  # (nu, rows), (cols, nv)
        self._cache: dict[bytes, np.ndarray] = {}
        # as pressure_contrast_core.contrast_hops takes it: fixed columns, profile products, pairs, scale cap
        self.core_arguments = (self._fixed, self._u_t, self._v_prod, self._u_pair, self._v_pair,
                               float(self.scale_cap))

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

    def normal(self, w: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``(m, p, p)`` normal matrices X^T diag(w) X of weights ``w (m, taxels)`` on design ``x``, as the
        robust fit forms them (feedback/pressure_contrast_core.py)."""
        out = np.empty((w.shape[0], self.parameters, self.parameters))
        pressure_contrast_core.normal_matrices(np.ascontiguousarray(w, dtype=float), x, self._u_t, self._v_prod,
                                               self._u_pair, self._v_pair, out)
        return out


def contrast_reference_for(device, pattern: UniformPattern | None) -> ContrastReference:
    """The reference of a ``feedback.device_config.DeviceConfig``'s face: with the calibration's uniform
    ``pattern`` if it was measured on a face of this geometry (shape, pitch, hinge), else the fitted rim's;
    the reference's ``note`` says which and why."""
    why = None if pattern is None else pattern.mismatch(device.rows, device.cols, device.info.pitch_mm,
                                                        device.hinge_mm)
    if pattern is not None and why is None:
        ref = ContrastReference(device.rows, device.cols, pattern)
        ref.note = (f"uniform pattern of {pattern.sheets} sheets (misfit {100 * np.median(pattern.misfit):.2f} % "
                    f"median, {100 * np.max(pattern.misfit):.2f} % most), looked up at the measured thickness "
                    "and the ratio's modulus")
        return ref
    ref = ContrastReference(device.rows, device.cols)
    ref.note = "rim fitted each hop (" + ("the calibration has no uniform pattern" if pattern is None else why) + ")"
    return ref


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
    return _stiff_surface(modulus_kpa, usable, STIFF_SURFACE_CONTRAST)[0]


def stiff_surface(modulus_kpa: np.ndarray, usable: np.ndarray, contrast: float = STIFF_SURFACE_CONTRAST
                  ) -> np.ndarray:
    """``(k, rows, cols)``: taxels whose surface the force ratio reads at least ``contrast`` times the
    read taxels' lower quartile in contact (``modulus_kpa``: NaN unread, +inf stiffer than measurable)."""
    return _stiff_surface(modulus_kpa, usable, contrast)[1]


def _stiff_surface(modulus_kpa, usable, contrast) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(modulus_kpa, dtype=float)
    k = m.shape[0]
    base, stiff = np.empty(k), np.empty(m.shape, dtype=bool)
    pressure_contrast_core.stiff_surface_hops(np.ascontiguousarray(m.reshape(k, -1)),
                                              np.ascontiguousarray(np.broadcast_to(usable, m.shape).reshape(k, -1)),
                                              float(contrast), base, stiff.reshape(k, -1))
    return base, stiff


def pressure_contrast(reference: ContrastReference, total_force_n: np.ndarray, contact: np.ndarray,
                      noise_n: np.ndarray | float, modulus_kpa: np.ndarray | None = None,
                      thickness_mm: np.ndarray | None = None) -> PressureContrast:
    """The contrast of k hops' quasi-static total forces ``(k, rows, cols)`` where in ``contact``.

    ``noise_n``: the standard deviation of a taxel's hop force from the films' noise (N; a number or
    ``(rows, cols)``). ``modulus_kpa``: what the force ratio reads at the surface (NaN unread, +inf
    stiffer than measurable), if known: taxels whose surface reads stiff are left out of the reference
    (they are not uniform tissue by the ratio's own reading), so a large stiff surface inclusion cannot
    become the reference of the tissue around it; the others' median is the modulus the reference's
    pattern is looked up at. ``thickness_mm`` ``(k,)``: the tissue's measured thickness (NaN: not
    measured), the thickness it is looked up at.
    """
    force = np.asarray(total_force_n, dtype=float)
    k = force.shape[0]
    flat = np.ascontiguousarray(force.reshape(k, -1))
    taxels = flat.shape[1]
    contact = np.asarray(contact, dtype=bool)
    if contact.shape != force.shape:
        contact = np.broadcast_to(contact, force.shape)
    contact = np.ascontiguousarray(contact.reshape(k, -1))
    read = modulus_kpa is not None
    modulus = np.ascontiguousarray(np.asarray(modulus_kpa, dtype=float).reshape(k, -1)) if read else _NONE
    thickness = np.full(k, np.nan) if thickness_mm is None else np.ascontiguousarray(thickness_mm, dtype=float).ravel()
    patterned = reference.pattern is not None and thickness_mm is not None
    rim = reference if reference.partial is None else reference.partial
    most = max(reference.parameters, rim.parameters)
    usable, inside = np.empty((k, taxels), dtype=bool), np.empty((k, taxels), dtype=bool)
    fit, on_pattern, looked_up_at = np.empty(k, dtype=bool), np.empty(k, dtype=bool), np.empty(k)
    pressure_contrast_core.contrast_inputs(flat, contact, modulus, read, thickness, patterned,
                                           max(MIN_FIT_TAXELS, 2 * most), reference.parameters + 2,
                                           STIFF_SURFACE_CONTRAST, usable, inside, fit, on_pattern, looked_up_at)
    looked_up = _NONE
    if on_pattern.any():  # the pattern looked up at these hops' thickness and modulus
        looked_up = np.zeros((k, taxels))
        looked_up[on_pattern] = reference.pattern.shape_at(thickness[on_pattern],
                                                           looked_up_at[on_pattern]).reshape(-1, taxels)
    noise = np.asarray(noise_n, dtype=float)
    if noise.shape != force.shape[1:]:  # a number: every taxel's
        noise = np.broadcast_to(noise, force.shape[1:])
    noise = np.ascontiguousarray(noise.ravel())
    if reference.pattern is None:  # no hop on a pattern: the rim's arguments in its place, unread
        pat_args, pat_sd, wedge = rim.core_arguments, _NO_TAXELS, _NO_TAXELS
    else:
        pat_args, pat_sd = reference.core_arguments, np.ascontiguousarray(reference.model_sd, dtype=float).ravel()
        wedge = np.asarray(reference.pattern.plane, dtype=float)
    contrast, se, scale = np.empty(force.shape), np.empty(force.shape), np.empty(k)
    pressure_contrast_core.contrast_hops(flat, usable, inside, fit, on_pattern, looked_up, noise, *reference.shape,
                                         *rim.core_arguments, float(rim.model_sd), *pat_args, pat_sd, wedge,
                                         RIDGE, contrast.reshape(k, -1), se.reshape(k, -1), scale)
    return PressureContrast(contrast, se, scale)


_NONE = np.empty((0, 0))  # no modulus read, no pattern looked up
_NO_TAXELS = np.empty(0)
