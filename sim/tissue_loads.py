"""Film loads per newton of jaw force, from the contact model, cached per phantom and jaw position.

``TissueLoads`` puts the contact model (``sim.contact.JawContact``: the taxel
cells and the 3D layer) at one jaw position, solves once per position (and per
pulse level of a pulsing vessel, per load level of strain-stiffening tissue) and
keeps the answers, so a grasp held in one place costs one factorisation of the
layer (a fraction of a second for 16 x 8 taxels, benchmarks/bench_contact.py),
not one per frame.

Strain stiffening (a phantom with ``stiffening = "neo-hookean"``): the films see
changes of force, so what they carry is the integral of the tangent split over
the load, F_film(F) = integral of unit(E_t(F')) dF' from 0 to F, with the
incompressible neo-Hookean tangent modulus E_t = E (1 + 2 lambda^-3)/3 at the
stretch lambda where the mean nominal stress (E/3)(lambda^-2 - lambda) equals
the jaw force over the contact area. Tabulated over the load, interpolated per frame.

The jaw gap: the tissue's compressed thickness, lambda T, with the same stretch
(``stretch``) for every phantom: a linear-elastic phantom's films follow its
small-strain split (what its modulus means), while its thickness under a grasp
follows the neo-Hookean law of the same small-strain modulus, so the gap never
runs through the tissue as a linear squeeze would at 6 N (docs/simulator.md).
"""

from __future__ import annotations

import numpy as np

from devices.types import DeviceInfo
from sim.contact import FaceGeometry, jaw_contact
from sim.phantoms import Phantom

PULSE_LEVELS = 9  # solves across a vessel's pulse (linear interpolation between them)
LOAD_LEVELS = 33  # load levels of strain-stiffening tissue (the split interpolated between SCALE_LEVELS)
SCALE_LEVELS = 9  # solves across the tangent modulus's range, interpolated in its logarithm
MIN_STRETCH = 0.2  # the neo-Hookean stretch is not followed below this (80 % compression)


def neo_hookean_stretch(stress_over_modulus) -> np.ndarray:
    """Stretch lambda in (0, 1] with (lambda^-2 - lambda)/3 = s (uniaxial compression, incompressible)."""
    s = np.maximum(np.asarray(stress_over_modulus, dtype=float), 0.0)
    lam = np.ones_like(s)
    for _ in range(60):  # Newton on f = lambda^-2 - lambda - 3 s, decreasing and convex: monotone
        inv = 1.0 / lam
        f = inv * inv - lam - 3.0 * s
        new = np.clip(lam + f / (2.0 * inv**3 + 1.0), MIN_STRETCH, 1.0)
        done = np.array_equal(new, lam) or float(np.max(np.abs(new - lam))) < 1e-15
        lam = new
        if done:  # converged (quadratically: a handful of steps), or held at MIN_STRETCH
            break
    return lam


class TissueLoads:
    """Per-taxel (rigid, total) film force per newton of jaw force on one phantom at one position."""

    def __init__(self, phantom: Phantom, info: DeviceInfo, face: FaceGeometry, x_mm: float, y_mm: float) -> None:
        self.phantom, self.face = phantom, face
        self._contact = jaw_contact(phantom, face, (float(x_mm), float(y_mm)))
        self._pulsing = [(i, inc) for i, inc in enumerate(phantom.inclusions)
                         if inc.pulsing and self._contact.touches(i)]
        self._cache: dict[tuple, np.ndarray] = {}
        self._stiffening_table: tuple[np.ndarray, np.ndarray] | None = None
        self._area: tuple[float, float] | None = None  # (contact area mm^2, mean modulus kPa)

    @property
    def on_tissue(self) -> bool:
        return self._contact.on_tissue

    def prepare(self, max_force_n: float) -> None:
        """Solve now what frames at this position will need (the layer's factorisation is the cost), so
        that the first ``generate`` after a move does not stall the stream; then let the factorisation go."""
        self.unit()
        if self._pulsing:
            self.pulsing_units(np.zeros(1))
        if self.phantom.stiffening is not None:
            self.stiffened_film_forces(np.zeros(1), max_force_n)
        for g, _tau in self.phantom.prony:
            self.unit(1.0 + g)
        self._contact.release()

    def _solve(self, table: np.ndarray, scale: float, key: tuple) -> np.ndarray:
        got = self._cache.get(key)
        if got is None:
            got = self._contact.solve(table, scale).unit_loads()
            got.flags.writeable = False  # shared with other simulators of the same contact
            self._cache[key] = got
        return got

    def unit(self, scale: float = 1.0) -> np.ndarray:
        """``(rows, cols, 2)`` film newtons per jaw newton with the moduli scaled by ``scale``."""
        return self._solve(self._contact.base_table(), scale, ("unit", round(float(scale), 12)))

    def stretch(self, jaw_force_n) -> np.ndarray:
        """The tissue's stretch lambda (1 unloaded) at jaw forces F: neo-Hookean under F over the contact area."""
        if self._area is None:
            self._area = self._contact.contact_area_and_modulus()
        area_mm2, mean_e_kpa = self._area
        if area_mm2 == 0:
            return np.ones(np.shape(jaw_force_n))
        stress_kpa = np.maximum(np.asarray(jaw_force_n, dtype=float), 0.0) / area_mm2 * 1e3  # N/mm^2 -> kPa
        return neo_hookean_stretch(stress_kpa / mean_e_kpa)

    def jaw_gap_mm(self, jaw_force_n, opening, open_stroke_mm: float) -> np.ndarray:
        """The jaw gap (mm): lambda T while it squeezes, T plus the opening times the stroke while off the tissue."""
        t = self._contact.thickness_mm  # under the jaw's centre
        force = np.asarray(jaw_force_n, dtype=float)
        lifted = t + open_stroke_mm * np.asarray(opening, dtype=float)
        return np.where(force > 0, t * self.stretch(force), lifted)

    def pulsing_units(self, t_s: np.ndarray) -> np.ndarray:
        """``(m, rows, cols, 2)`` unit loads at times t: diastole plus each vessel's pulse, interpolated."""
        base = self.unit()
        out = np.broadcast_to(base, (t_s.size, *base.shape)).copy()
        levels = np.linspace(0.0, 1.0, PULSE_LEVELS)
        for i, inc in self._pulsing:
            table = np.empty((PULSE_LEVELS, *base.shape))
            for k, level in enumerate(levels):
                moduli = self._contact.base_table()
                moduli[i] = inc.modulus_kpa + level * inc.pulse_kpa
                table[k] = self._solve(moduli, 1.0, ("pulse", i, k)) - base
            wave = 0.5 * (1.0 + np.sin(2 * np.pi * inc.pulse_hz * np.asarray(t_s, dtype=float)))
            pos = wave * (PULSE_LEVELS - 1)
            lo = np.minimum(pos.astype(int), PULSE_LEVELS - 2)
            frac = (pos - lo)[:, None, None, None]
            out += table[lo] * (1 - frac) + table[lo + 1] * frac
        return out

    def _scaled_units(self, scales: np.ndarray) -> np.ndarray:
        """Unit loads at many modulus scales: solved at SCALE_LEVELS of them, interpolated in ln(scale)."""
        lo, hi = float(scales.min()), float(scales.max())
        if hi <= lo * (1 + 1e-9):
            return np.stack([self.unit(lo)] * scales.size)
        levels = np.geomspace(lo, hi, SCALE_LEVELS)
        solved = np.stack([self.unit(s) for s in levels])
        pos = np.interp(np.log(scales), np.log(levels), np.arange(SCALE_LEVELS))
        i = np.minimum(pos.astype(int), SCALE_LEVELS - 2)
        frac = (pos - i)[:, None, None, None]
        return solved[i] * (1 - frac) + solved[i + 1] * frac

    def stiffened_film_forces(self, jaw_force_n: np.ndarray, max_force_n: float) -> np.ndarray:
        """``(m, rows, cols, 2)`` film forces (N) of neo-Hookean tissue at jaw forces F (quasi-static)."""
        if self._stiffening_table is None or self._stiffening_table[0][-1] < max_force_n:
            top = max(float(max_force_n), 1e-6) * 1.05
            forces = np.linspace(0.0, top, LOAD_LEVELS)
            lam = self.stretch(forces)
            tangent = (1.0 + 2.0 * lam**-3) / 3.0
            units = self._scaled_units(tangent)
            # cumulative trapezoid of the tangent split over the load
            steps = 0.5 * (units[1:] + units[:-1]) * np.diff(forces)[:, None, None, None]
            integral = np.concatenate([np.zeros((1, *units.shape[1:])), np.cumsum(steps, axis=0)])
            self._stiffening_table = (forces, integral)
        forces, integral = self._stiffening_table
        f = np.clip(np.asarray(jaw_force_n, dtype=float), 0.0, forces[-1])
        pos = f / forces[-1] * (LOAD_LEVELS - 1)
        lo = np.minimum(pos.astype(int), LOAD_LEVELS - 2)
        frac = (pos - lo)[:, None, None, None]
        return integral[lo] * (1 - frac) + integral[lo + 1] * frac

