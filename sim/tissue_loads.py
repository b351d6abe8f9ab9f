"""Film loads per newton of jaw force, from the contact model, cached per phantom and jaw position.

``TissueLoads`` samples the phantom on the contact model's cells under the jaw
(``sim.contact``), solves once per position (and per pulse level of a pulsing
vessel, per load level of strain-stiffening tissue) and keeps the answers, so a
grasp held in one place costs one sparse solve (about 10 ms for 16 x 8 taxels),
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
from sim.contact import FaceGeometry, cell_centres_mm, solve_contact
from sim.phantoms import Phantom

PULSE_LEVELS = 9  # solves across a vessel's pulse (linear interpolation between them)
LOAD_LEVELS = 33  # solves across the load of strain-stiffening tissue
MIN_STRETCH = 0.2  # the neo-Hookean stretch is not followed below this (80 % compression)


def cells_per_taxel(info: DeviceInfo) -> int:
    """4 x 4 cells a taxel (converged to 0.1 %, docs/simulator.md), fewer on large arrays."""
    return max(1, min(4, 256 // max(info.rows, info.cols)))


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

    def __init__(self, phantom: Phantom, info: DeviceInfo, face: FaceGeometry,
                 x_mm: float, y_mm: float, coupling: float = 1.0) -> None:
        self.phantom, self.face, self.coupling = phantom, face, float(coupling)
        n = cells_per_taxel(info)
        x, y = cell_centres_mm(info.rows, info.cols, info.pitch_mm, n, x_mm, y_mm)
        self._x, self._y = np.meshgrid(x, y, indexing="ij")
        self._cell_area_mm2 = (info.pitch_mm / n) ** 2
        index = phantom.paint(self._x, self._y)
        self._pulsing = [(i, inc) for i, inc in enumerate(phantom.inclusions)
                         if inc.pulsing and (index == i).any()]
        self._index = index
        base = phantom.modulus_at(self._x, self._y, 0.0)
        for i, inc in self._pulsing:  # diastole: the pulse's low end
            base[index == i] = inc.modulus_kpa
        self.base_modulus_kpa = np.nan_to_num(base, nan=0.0)
        self._cache: dict[tuple, np.ndarray] = {}
        self._stiffening_table: tuple[np.ndarray, np.ndarray] | None = None
        self._contact: tuple[float, float] | None = None  # (contact area mm^2, mean modulus kPa)

    @property
    def on_tissue(self) -> bool:
        return bool((self.base_modulus_kpa > 0).any())

    def _solve(self, modulus: np.ndarray, key: tuple) -> np.ndarray:
        got = self._cache.get(key)
        if got is None:
            got = solve_contact(modulus, self.phantom.thickness_mm, self.face, self.coupling).unit_loads()
            self._cache[key] = got
        return got

    def unit(self, scale: float = 1.0) -> np.ndarray:
        """``(rows, cols, 2)`` film newtons per jaw newton with the moduli scaled by ``scale``."""
        return self._solve(self.base_modulus_kpa * scale, ("unit", round(float(scale), 12)))

    def stretch(self, jaw_force_n) -> np.ndarray:
        """The tissue's stretch lambda (1 unloaded) at jaw forces F: neo-Hookean under F over the contact area."""
        if self._contact is None:
            on = self.base_modulus_kpa > 0
            self._contact = (float(on.sum() * self._cell_area_mm2),
                             float(self.base_modulus_kpa[on].mean()) if on.any() else 0.0)
        area_mm2, mean_e_kpa = self._contact
        if area_mm2 == 0:
            return np.ones(np.shape(jaw_force_n))
        stress_kpa = np.maximum(np.asarray(jaw_force_n, dtype=float), 0.0) / area_mm2 * 1e3  # N/mm^2 -> kPa
        return neo_hookean_stretch(stress_kpa / mean_e_kpa)

    def jaw_gap_mm(self, jaw_force_n, opening, open_stroke_mm: float) -> np.ndarray:
        """The jaw gap (mm): lambda T while it squeezes, T plus the opening times the stroke while off the tissue."""
        t = self.phantom.thickness_mm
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
                modulus = self.base_modulus_kpa.copy()
                modulus[self._index == i] = inc.modulus_kpa + level * inc.pulse_kpa
                table[k] = self._solve(modulus, ("pulse", i, k)) - base
            wave = 0.5 * (1.0 + np.sin(2 * np.pi * inc.pulse_hz * np.asarray(t_s, dtype=float)))
            pos = wave * (PULSE_LEVELS - 1)
            lo = np.minimum(pos.astype(int), PULSE_LEVELS - 2)
            frac = (pos - lo)[:, None, None, None]
            out += table[lo] * (1 - frac) + table[lo + 1] * frac
        return out

    def stiffened_film_forces(self, jaw_force_n: np.ndarray, max_force_n: float) -> np.ndarray:
        """``(m, rows, cols, 2)`` film forces (N) of neo-Hookean tissue at jaw forces F (quasi-static)."""
        if self._stiffening_table is None or self._stiffening_table[0][-1] < max_force_n:
            top = max(float(max_force_n), 1e-6) * 1.05
            forces = np.linspace(0.0, top, LOAD_LEVELS)
            lam = self.stretch(forces)
            tangent = (1.0 + 2.0 * lam**-3) / 3.0
            units = np.stack([self.unit(f) for f in tangent])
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

