"""The thickness law: fitted from samples of several thicknesses, and what it does to a reading and its interval.

The samples are made from a known law (the curve's model at a chosen sensing depth D) with noise, so
the fit's answer can be judged: D recovered within its stated error, "none" for a device whose ratio
does not depend on thickness, "assumed" (the paper's law, with the model-form term) from one
thickness. What would catch a wrong answer: a fit that always says "none" or always the paper's law,
a reading corrected by a law the calibration did not measure, an interval that ignores the law's error.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from feedback.calibrated_curve import CalibratedCurve
from feedback.calibration_data import CalibrationData, CalibrationSample
from feedback.calibration_fit import fit_calibration
from feedback.model import solve_sensor
from feedback.reading import CurveUncertainty, read_modulus
from feedback.thickness_law import ThicknessLaw

A, S_TRUE, T_REF = 11.6, 0.2, 3.0
MODULI = (2.0, 5.0, 12.0, 30.0, 80.0, 200.0)


def _data(thicknesses, depth_mm, noise=0.001, seed=1) -> CalibrationData:
    law = ThicknessLaw("calibrated", T_REF, depth_mm)
    rng = np.random.default_rng(seed)
    samples = []
    for t in thicknesses:
        for e in MODULI:
            e_eq = e / float(law.factor(t))
            ratio = float(solve_sensor(np.array([S_TRUE * e_eq]), A, 0.0).force_ratio[0]) + noise * rng.standard_normal()
            samples.append(CalibrationSample(f"{e:g}-{t:g}", e * 0.995, e * 1.005, ratio, "made", thickness_mm=t))
    return CalibrationData(Path("synthetic.toml"), "synthetic", "test", A, 24.0, T_REF, max(noise, 1e-4),
                           (0.0, 20.0), 0.003, 16, tuple(samples))


def test_a_measured_sensing_depth_is_recovered_within_its_error():
    fit = fit_calibration(_data((1.0, 3.0, 8.0), depth_mm=2.0))
    law = fit.thickness_law
    assert law.kind == "calibrated" and law.calibrated_thickness_mm == (1.0, 8.0)
    assert abs(math.log(law.sensing_depth_mm / 2.0)) < 3 * law.ln_depth_se + 0.05
    assert 0 < law.ln_depth_se < 0.5
    # a reading at 8 mm is corrected by the measured law (tanh), not the paper's T/T_ref
    assert float(law.factor(8.0)) == pytest.approx(2.0 * math.tanh(4.0) / (2.0 * math.tanh(1.5)), rel=0.1)
    assert float(law.factor(8.0)) < 8.0 / 3.0


def test_a_ratio_that_does_not_depend_on_thickness_gets_no_correction():
    fit = fit_calibration(_data((1.5, 3.0, 6.0), depth_mm=0.05))
    law = fit.thickness_law
    assert law.kind == "none" and "no correction" in law.describe()
    assert law.sensing_depth_mm < 1.5  # its 95 % upper bound lies below the thinnest sample
    np.testing.assert_array_equal(law.factor(np.array([1.0, 3.0, 9.0])), 1.0)
    assert np.all(law.log_slope(np.array([1.0, 9.0])) == 0.0)


def test_the_papers_law_is_recovered_when_the_data_follow_it():
    fit = fit_calibration(_data((1.5, 3.0, 6.0), depth_mm=1e4))
    law = fit.thickness_law
    assert law.kind == "calibrated" and law.sensing_depth_mm > 30.0
    assert float(law.factor(6.0)) == pytest.approx(2.0, rel=0.02)


def test_one_thickness_assumes_the_papers_law_and_says_so():
    fit = fit_calibration(_data((3.0,), depth_mm=2.0))
    law = fit.thickness_law
    assert law.kind == "assumed" and "not measured" in law.describe()
    assert float(law.factor(6.0)) == pytest.approx(2.0)
    # the model-form term: a rectangle from no correction (1) to the full one (2) in ln E
    assert float(law.model_form_term(6.0)) == pytest.approx(math.log(2.0) / math.sqrt(3.0))
    assert float(law.model_form_term(3.0)) == 0.0


def _curve(law: ThicknessLaw):
    """A curve of the synthetic sensor built whole with ``law`` (its uncertainty: a little scatter)."""
    return CalibratedCurve(A, S_TRUE, 0.0, (0.5, 5000.0), uncertainty=CurveUncertainty(ratio_scatter=0.002, dof=30),
                           thickness_law=law)


def test_a_reading_follows_the_law_in_force_and_its_interval_its_uncertainty():
    ratio = np.array([0.3])
    none = read_modulus(_curve(ThicknessLaw("none", T_REF, 0.1)), ratio, 0.0, thickness_mm=6.0, thickness_sd_mm=0.6)
    paper = read_modulus(_curve(ThicknessLaw.paper(T_REF)), ratio, 0.0, thickness_mm=6.0, thickness_sd_mm=0.6)
    at_ref = read_modulus(_curve(ThicknessLaw.paper(T_REF)), ratio, 0.0, thickness_mm=3.0, thickness_sd_mm=0.0)
    assert none.modulus_kpa[0] == pytest.approx(at_ref.modulus_kpa[0])
    assert paper.modulus_kpa[0] == pytest.approx(2 * at_ref.modulus_kpa[0])
    width = lambda r: math.log(r.hi_kpa[0] / r.lo_kpa[0])  # noqa: E731
    # no dependence: the thickness's uncertainty adds nothing; the assumed law adds its own and the model form
    assert width(none) == pytest.approx(width(at_ref), rel=1e-9)
    assert width(paper) > width(at_ref) + 0.5
    measured = ThicknessLaw("calibrated", T_REF, 2.0, 0.2, (1.0, 8.0))
    m = read_modulus(_curve(measured), ratio, 0.0, thickness_mm=6.0, thickness_sd_mm=0.6)
    assert at_ref.modulus_kpa[0] < m.modulus_kpa[0] < paper.modulus_kpa[0]
    assert width(at_ref) < width(m) < width(paper)
    assert m.lo_kpa[0] <= m.modulus_kpa[0] <= m.hi_kpa[0]


def test_a_bad_law_is_a_clear_error():
    with pytest.raises(ValueError, match="thickness law must be one of"):
        ThicknessLaw("guessed", 3.0)
    with pytest.raises(ValueError, match="sensing_depth_mm"):
        ThicknessLaw("calibrated", 3.0, -1.0)
    assert replace(ThicknessLaw.paper(3.0), kind="none").factor(7.0) == 1.0


def test_coverage_factor_of_one_number_is_the_arrays():
    """One degrees-of-freedom number (each reading's call) takes a shorter path: the same factor as in an array."""
    from feedback.reading import _MAX_DOF, coverage_factor

    for coverage in (0.68, 0.95, 0.99):
        for dof in (0, 0.5, 1, 1.9, 2, 7, 29.99, 30, _MAX_DOF - 1, _MAX_DOF, _MAX_DOF + 5, 1e300, -3,
                    np.inf, -np.inf, np.nan, np.int64(12), 12):
            one = coverage_factor(coverage, dof)
            assert np.shape(one) == ()
            assert float(one) == float(coverage_factor(coverage, np.array([dof], dtype=float))[0]), (coverage, dof)
