"""How a device's force ratio depends on the tissue's thickness: a law the calibration measures.

The paper's model puts the thickness into lam = E T_c/(E_c T), so a ratio read on
tissue T thick means E = E_ref(ratio) T/T_ref. That holds only while the pillars
are large against the tissue. A pillar pattern of pitch p decays within a depth
of order p/7 of the face, and tissue deeper than that does not change the
ratio (docs/model.md, "Thickness"). One law covers both: the ratio is the
reference curve's at the equivalent modulus

    E_eq = E T_eff(T_ref)/T_eff(T),   T_eff(T) = D tanh(T/D),

with D the device's effective sensing depth. D -> infinity is the paper's law
(T_eff = T); D much smaller than the tissue is no dependence (T_eff = D).
Inverting, a reading is E = E_ref(ratio) T_eff(T)/T_eff(T_ref).

Three kinds, each saying what is known:

- ``calibrated``: D fitted to samples of several thicknesses, with the standard
  error of ln D;
- ``none``: fitted, and the ratio does not depend on thickness over the
  thicknesses calibrated (holding D at its smallest fits as well, by chi^2):
  no correction at all, with D's 95 % upper bound reported;
- ``assumed``: every sample had one thickness, so nothing was measured; the
  paper's law is applied and the interval carries a model-form term, a
  rectangular distribution between no correction and the full correction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError

LAW_KINDS = ("calibrated", "none", "assumed")


@dataclass(frozen=True)
class ThicknessLaw:
    """The thickness law of a calibration (see the module doc); immutable, vectorised."""

    kind: str
    reference_thickness_mm: float
    sensing_depth_mm: float = math.inf
    ln_depth_se: float = 0.0
    calibrated_thickness_mm: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in LAW_KINDS:
            raise InvalidValueError(f"thickness law must be one of {', '.join(LAW_KINDS)}, got {self.kind!r}")
        t, d = self.reference_thickness_mm, self.sensing_depth_mm
        if not (math.isfinite(t) and t > 0):
            raise InvalidValueError(f"reference_thickness_mm must be positive and finite, got {t!r}")
        if not (d > 0):
            raise InvalidValueError(f"sensing_depth_mm must be positive (inf: the paper's law), got {d!r}")
        if not (math.isfinite(self.ln_depth_se) and self.ln_depth_se >= 0):
            raise InvalidValueError(f"ln_depth_se must be >= 0, got {self.ln_depth_se!r}")

    @classmethod
    def paper(cls, reference_thickness_mm: float) -> ThicknessLaw:
        """The paper's lam law, assumed (a calibration made at one thickness)."""
        return cls("assumed", reference_thickness_mm)

    def effective_mm(self, thickness_mm) -> np.ndarray:
        """T_eff(T) = D tanh(T/D) (T itself for D = inf)."""
        t = np.asarray(thickness_mm, dtype=float)
        d = self.sensing_depth_mm
        if math.isinf(d):
            return t
        return d * np.tanh(t / d)

    def factor(self, thickness_mm) -> np.ndarray:
        """What the reference curve's modulus is multiplied by for tissue this thick."""
        if self.kind == "none":
            return np.ones(np.shape(thickness_mm))
        return self.effective_mm(thickness_mm) / self.effective_mm(self.reference_thickness_mm)

    def log_slope(self, thickness_mm) -> np.ndarray:
        """d ln(factor)/d ln T: how much a relative thickness error moves the reading (0 to 1)."""
        t = np.asarray(thickness_mm, dtype=float)
        if self.kind == "none":
            return np.zeros(t.shape)
        d = self.sensing_depth_mm
        if math.isinf(d):
            return np.ones(t.shape)
        x = np.minimum(t / d, 350.0)
        return np.where(x < 1e-8, 1.0, 2.0 * x / np.sinh(2.0 * x))

    def depth_term(self, thickness_mm) -> np.ndarray:
        """Standard uncertainty of ln(factor) from D's: d ln(factor)/d ln D times se(ln D)."""
        t = np.asarray(thickness_mm, dtype=float)
        if self.kind != "calibrated" or self.ln_depth_se == 0 or math.isinf(self.sensing_depth_mm):
            return np.zeros(t.shape)

        def g(tt):  # d ln T_eff / d ln D = 1 - (T/D) / (sinh(T/D) cosh(T/D))
            x = np.minimum(np.asarray(tt, dtype=float) / self.sensing_depth_mm, 350.0)
            return 1.0 - np.where(x < 1e-8, 1.0, 2.0 * x / np.sinh(2.0 * x))

        return np.abs(g(t) - g(self.reference_thickness_mm)) * self.ln_depth_se

    def model_form_term(self, thickness_mm) -> np.ndarray:
        """Standard uncertainty of ln(factor) for a law not measured: a rectangle from no correction to all."""
        t = np.asarray(thickness_mm, dtype=float)
        if self.kind != "assumed":
            return np.zeros(t.shape)
        return np.abs(np.log(self.factor(t))) / math.sqrt(3.0)

    def describe(self) -> str:
        """One line for people: which law is in force."""
        ref = f"reference {self.reference_thickness_mm:g} mm"
        if self.kind == "none":
            span = self.calibrated_thickness_mm
            over = f" over {span[0]:g}-{span[1]:g} mm" if span else ""
            return (f"none: the ratio does not depend on thickness{over} "
                    f"(sensing depth below {self.sensing_depth_mm:.2g} mm at 95 %); no correction")
        if self.kind == "assumed":
            return (f"assumed: the paper's E proportional to T ({ref}), not measured (one calibration "
                    "thickness); intervals carry the model-form term")
        se = math.expm1(self.ln_depth_se) * 100
        return f"calibrated: sensing depth {self.sensing_depth_mm:.3g} mm (+-{se:.0f} %), {ref}"

    def as_dict(self) -> dict:
        return {"kind": self.kind, "reference_thickness_mm": self.reference_thickness_mm,
                "sensing_depth_mm": None if math.isinf(self.sensing_depth_mm) else self.sensing_depth_mm,
                "ln_depth_se": self.ln_depth_se,
                "calibrated_thickness_mm": list(self.calibrated_thickness_mm) if self.calibrated_thickness_mm else None,
                "summary": self.describe()}
