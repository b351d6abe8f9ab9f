"""The calibrated curve: fit on the paper's data, inverse, flags, calibration files."""

import numpy as np
import pytest

from devices.errors import FileFormatError, InvalidValueError
from feedback.calibrated_curve import CalibratedCurve
from feedback.calibration import (
    fit_calibration,
    load_calibration,
    load_calibration_data,
    write_calibration,
)
from feedback.model import solve_sensor
from feedback.types import Flag
from resources import resource_path

PAPER_DATA = resource_path("calibration", "paper-table3.toml")
TABLE3 = {"1": 0.329, "2": 0.139, "3": 0.178, "4": 0.223, "5": 0.168, "6": 0.283}


@pytest.fixture(scope="module")
def paper_fit():
    return fit_calibration(load_calibration_data(PAPER_DATA))


@pytest.fixture(scope="module")
def shipped():
    """The paper prototype's calibration (the Table 3 fit; the shipped default is the simulated device's)."""
    return load_calibration(resource_path("calibration", "paper-prototype.toml"))


def test_paper_data_file_holds_table3_and_section_4_1():
    data = load_calibration_data(PAPER_DATA)
    assert {s.sample_id: s.force_ratio for s in data.samples} == TABLE3
    s1 = next(s for s in data.samples if s.sample_id == "1")
    assert (s1.modulus_lo_kpa, s1.modulus_hi_kpa) == (109.8, 114.5)
    s6 = next(s for s in data.samples if s.sample_id == "6")
    assert s6.modulus_lo_kpa < 102.59 < s6.modulus_hi_kpa
    assert data.area_ratio == 11.6 and data.compliant_modulus_kpa == 24.0 and data.tissue_thickness_mm == 3.0


def test_inverse_orders_table3_like_the_ratios(shipped):
    ids = sorted(TABLE3)
    ratios = np.array([TABLE3[i] for i in ids])
    est = shipped.invert(ratios)
    assert np.all(est.flag == Flag.OK)
    assert [ids[i] for i in np.argsort(est.modulus_kpa)] == [ids[i] for i in np.argsort(ratios)]


def test_sample_1_lands_in_its_measured_range_widened_by_15_percent(shipped):
    e = shipped.invert(0.329).modulus_kpa
    assert 109.8 * 0.85 <= e <= 114.5 * 1.15


def test_fit_reports_parameters_uncertainty_and_residuals(paper_fit):
    f = paper_fit
    assert 0 < f.s_per_kpa and 0 <= f.flexibility <= 20
    assert 0 < f.s_per_kpa_se < f.s_per_kpa
    assert len(f.residuals) == 6
    measured = np.array([r.sample.force_ratio for r in f.residuals])
    fitted = np.array([r.fitted_ratio for r in f.residuals])
    np.testing.assert_allclose([r.residual for r in f.residuals], measured - fitted)
    assert f.rms_ratio_error == pytest.approx(np.sqrt(np.mean((measured - fitted) ** 2)))
    # The fitted ratios are the model's, evaluated independently here.
    mid = np.array([r.sample.modulus_mid_kpa for r in f.residuals])
    np.testing.assert_allclose(fitted, solve_sensor(f.s_per_kpa * mid, 11.6, f.flexibility).force_ratio)


def test_fit_is_a_minimum_of_the_effective_variance_chi2(paper_fit):
    """Moving either parameter off the fit raises chi2, recomputed here from its definition."""
    f = paper_fit
    data = f.data
    lo = np.array([s.modulus_lo_kpa for s in data.samples])
    hi = np.array([s.modulus_hi_kpa for s in data.samples])
    mid, u = 0.5 * (lo + hi), 0.5 * (hi - lo) / np.sqrt(3)
    meas = np.array([s.force_ratio for s in data.samples])

    def chi2(s, k):
        fr = solve_sensor(s * mid, 11.6, k).force_ratio
        slope = (solve_sensor(s * mid * 1.001, 11.6, k).force_ratio
                 - solve_sensor(s * mid * 0.999, 11.6, k).force_ratio) / (0.002 * mid)
        return np.sum((meas - fr) ** 2 / ((slope * u) ** 2 + data.ratio_sd ** 2))

    best = chi2(f.s_per_kpa, f.flexibility)
    assert best == pytest.approx(f.chi2, rel=1e-9)
    for ds, dk in [(1.002, 0), (0.998, 0), (1, 0.005), (1, -0.005), (1.002, -0.005), (0.998, 0.005)]:
        assert chi2(f.s_per_kpa * ds, max(f.flexibility + dk, 0.0)) > best


def test_shipped_calibration_matches_a_fresh_fit(paper_fit, shipped):
    # s and kappa lie along a shallow, strongly correlated valley: another scipy release stops
    # elsewhere along it by ~1e-4 of a standard error (2e-5 relative, seen with scipy 1.17.1).
    # The shipped file must be this fit to a thousandth of the fit's own uncertainty.
    assert not paper_fit.flexibility_at_bound
    assert abs(shipped.s_per_kpa - paper_fit.s_per_kpa) <= 1e-3 * paper_fit.s_per_kpa_se
    assert abs(shipped.flexibility - paper_fit.flexibility) <= 1e-3 * paper_fit.flexibility_se
    assert shipped.area_ratio == 11.6
    assert shipped.modulus_range_kpa == paper_fit.modulus_range_kpa


def test_rigid_curve_is_the_closed_form():
    c = CalibratedCurve(11.6, 0.04, 0.0, (1.0, 1000.0))
    e = np.array([0.0, 1.0, 10.0, 100.0, 1000.0, np.inf])
    lam = 0.04 * e
    with np.errstate(invalid="ignore"):
        expected = np.where(np.isinf(lam), 1.0, (1 + lam) / (1 + lam + 11.6))
    np.testing.assert_allclose(c.force_ratio(e), expected, rtol=1e-8)


def test_round_trip_force_ratio_to_invert(shipped):
    lo, hi = shipped.modulus_range_kpa
    e = np.geomspace(lo, hi, 2001).reshape(3, 667)
    est = shipped.invert(shipped.force_ratio(e))
    assert est.modulus_kpa.shape == e.shape and est.flag.shape == e.shape
    assert np.all(est.flag == Flag.OK)
    np.testing.assert_allclose(est.modulus_kpa, e, rtol=2e-5)


def test_flags_and_nan_outside_the_measurable_range(shipped):
    r_lo, r_hi = shipped.ratio_range
    ratio = np.array([[np.nan, r_lo - 1e-6, r_lo], [0.5 * (r_lo + r_hi), r_hi, r_hi + 1e-6]])
    est = shipped.invert(ratio, ratio_se=0.01)
    assert est.flag.dtype == np.int8
    assert est.flag.tolist() == [[Flag.NO_READING, Flag.SOFTER_THAN_MEASURABLE, Flag.OK],
                                 [Flag.OK, Flag.OK, Flag.STIFFER_THAN_MEASURABLE]]
    bad = est.flag != Flag.OK
    for a in (est.modulus_kpa, est.lo_kpa, est.hi_kpa):
        assert np.all(np.isnan(a[bad])) and np.all(np.isfinite(a[~bad]))
    assert est.modulus_kpa[0, 2] == pytest.approx(shipped.modulus_range_kpa[0])
    assert est.modulus_kpa[1, 1] == pytest.approx(shipped.modulus_range_kpa[1])


def test_interval_is_the_inverse_of_ratio_minus_plus_se_clipped(shipped):
    ratio = np.array([0.15, 0.2, 0.3, shipped.ratio_range[0] + 0.001])
    se = np.array([0.01, 0.02, 0.0, 0.01])
    est = shipped.invert(ratio, se)
    np.testing.assert_allclose(est.lo_kpa[:3], shipped.invert(ratio[:3] - se[:3]).modulus_kpa)
    np.testing.assert_allclose(est.hi_kpa, shipped.invert(ratio + se).modulus_kpa)
    assert est.lo_kpa[2] == est.modulus_kpa[2] == est.hi_kpa[2]
    assert est.lo_kpa[3] == shipped.modulus_range_kpa[0]  # clipped, not extrapolated
    assert np.all(est.lo_kpa <= est.modulus_kpa) and np.all(est.modulus_kpa <= est.hi_kpa)
    unknown = shipped.invert([0.2], [np.nan])
    assert (unknown.lo_kpa[0], unknown.hi_kpa[0]) == shipped.modulus_range_kpa
    no_se = shipped.invert([0.2])
    assert no_se.lo_kpa[0] == no_se.modulus_kpa[0] == no_se.hi_kpa[0]


def test_scalar_and_empty_inputs(shipped):
    est = shipped.invert(0.2)
    assert est.modulus_kpa.shape == () and est.flag.shape == ()
    empty = shipped.invert(np.empty((0, 4)))
    assert empty.modulus_kpa.shape == (0, 4)


def test_recorded_ratio_range_must_match_the_curve(tmp_path):
    import tomllib

    import tomli_w

    doc = tomllib.loads(GOOD)
    doc["range"]["ratio"][0] += 0.01
    path = tmp_path / "edited.toml"
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(FileFormatError, match="range.ratio"):
        load_calibration(path)


def test_forward_curve_shapes(shipped):
    assert isinstance(shipped.force_ratio(10.0), np.ndarray) and shipped.force_ratio(10.0).shape == ()
    out = shipped.force_ratio(np.array([[np.nan, 0.0], [np.inf, 50.0]]))
    assert out.shape == (2, 2) and np.isnan(out[0, 0]) and out[1, 0] == 1.0
    assert 0 < out[0, 1] < out[1, 1] < 1


def test_estimate_arrays_are_read_only(shipped):
    est = shipped.invert(np.array([0.2, 0.3]))
    with pytest.raises(ValueError):
        est.modulus_kpa[0] = 1.0


def test_bad_values_name_the_argument(shipped):
    with pytest.raises(InvalidValueError, match="modulus_kpa"):
        shipped.force_ratio([10.0, -1.0])
    with pytest.raises(InvalidValueError, match="ratio_se"):
        shipped.invert([0.2], [-0.1])
    with pytest.raises(InvalidValueError, match="ratio_se"):
        shipped.invert([0.2, 0.3], [0.1, 0.1, 0.1])


def test_written_calibration_loads_back(paper_fit, tmp_path):
    path = write_calibration(paper_fit, tmp_path / "cal.toml")
    curve = load_calibration(path)
    assert curve.s_per_kpa == paper_fit.s_per_kpa
    assert curve.flexibility == paper_fit.flexibility
    text = path.read_text()
    for key in ("model_version", "created", "data_source", "rms_ratio_error", "s_per_kpa_se",
                "[[residual]]", "modulus_kpa", "flexibility_se"):
        assert key in text


GOOD = resource_path("calibration", "paper-prototype.toml").read_text()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("s_per_kpa = ", "s_per_kpa_x = ", 1), "curve.s_per_kpa"),
    (lambda t: t.replace("s_per_kpa = ", "s_per_kpa = -", 1), "curve.s_per_kpa"),
    (lambda t: t.replace("area_ratio = 11.6", 'area_ratio = "big"'), "curve.area_ratio"),
    (lambda t: t.replace("[range]", "[rang]"), "range"),
    (lambda t: t.replace('model_version = "', 'model_version = "old-'), "model_version"),
    (lambda t: t.replace("modulus_kpa = [", "modulus_kpa = [1e9, "), "range.modulus_kpa"),
    (lambda t: t.replace("[curve]", "[curve"), "not valid TOML"),
    (lambda t: t.replace("rms_ratio_error", "rms"), "fit.rms_ratio_error"),
    (lambda t: t.replace("[[residual]]", "[[resid]]"), "residual"),
    (lambda t: "", "format"),
    (lambda t: t.replace("created = \"", "created = \"yesterday "), "created"),
    (lambda t: t.replace("flexibility_at_bound = false", "flexibility_at_bound = 0"), "fit.flexibility_at_bound"),
    (lambda t: t.replace("dof = 4", "dof = 0"), "fit.dof"),
    (lambda t: t.replace("within_interval = ", "inside = ", 1), "residual[0].within_interval"),
    (lambda t: t.replace("elements_per_region = 16", "elements_per_region = 1.5"), "curve.elements_per_region"),
    (lambda t: t.replace("elements_per_region = 16", "elements_per_region = 100000000"),
     "curve.elements_per_region"),
    (lambda t: t, None),
])
def test_malformed_calibration_file_names_the_field(tmp_path, edit, field):
    path = tmp_path / "bad.toml"
    path.write_text(edit(GOOD))
    if field is None:  # control: an unchanged file loads
        load_calibration(path)
        return
    with pytest.raises(FileFormatError) as info:
        load_calibration(path)
    message = str(info.value)
    assert field in message and str(path) in message and "\n" not in message


DATA = PAPER_DATA.read_text()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("force_ratio = 0.329", "force_ratio = 1.5"), "sample[0].force_ratio"),
    (lambda t: t.replace("modulus_lo_kpa = 109.8", "modulus_lo_kpa = -109.8"), "sample[0].modulus_lo_kpa"),
    (lambda t: t.replace("modulus_hi_kpa = 114.5", "modulus_hi_kpa = 100.0"), "sample[0].modulus_hi_kpa"),
    (lambda t: t.replace("area_ratio = 11.6", "area_ratio = nan"), "sensor.area_ratio"),
    (lambda t: t.replace("flexibility_bounds = [0.0, 20.0]", "flexibility_bounds = [5.0, 1.0]"), "fit.flexibility_bounds"),
    (lambda t: t.replace('id = "3"', "id = 3"), "sample[2].id"),
    (lambda t: t.replace("[[sample]]", "[[samples]]"), "sample"),
    (lambda t: t.replace("flexibility_bounds = [0.0, 20.0]", "flexibility_bounds = [0.0, 1e308]"),
     "fit.flexibility_bounds"),
    (lambda t: t.replace("elements_per_region = 16", "elements_per_region = 100000000"),
     "fit.elements_per_region"),
    # absurd magnitudes: an OverflowError traceback, "math domain error", NaN in the file
    (lambda t: t.replace("ratio_sd = 0.01", "ratio_sd = 1e300"), "fit.ratio_sd"),
    (lambda t: t.replace("ratio_sd = 0.01", "ratio_sd = 1e-300"), "fit.ratio_sd"),
    (lambda t: t.replace("area_ratio = 11.6", "area_ratio = 1e-300"), "sensor.area_ratio"),
    (lambda t: t.replace("modulus_hi_kpa = 114.5", "modulus_hi_kpa = 1e308"), "sample[0].modulus_hi_kpa"),
])
def test_malformed_data_file_names_the_field(tmp_path, edit, field):
    path = tmp_path / "data.toml"
    path.write_text(edit(DATA))
    with pytest.raises(FileFormatError) as info:
        load_calibration_data(path)
    assert field in str(info.value)


def test_absurd_ratios_are_flagged_without_warnings(shipped):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = shipped.invert(np.array([np.inf, -np.inf, 1e300, -1e300, np.nan]), ratio_se=0.01)
    assert est.flag.tolist() == [Flag.STIFFER_THAN_MEASURABLE, Flag.SOFTER_THAN_MEASURABLE,
                                 Flag.STIFFER_THAN_MEASURABLE, Flag.SOFTER_THAN_MEASURABLE,
                                 Flag.NO_READING]
    assert np.all(np.isnan(est.modulus_kpa))


def test_invert_is_monotone_and_blocking_does_not_change_it(shipped):
    from feedback import calibrated_curve

    r_lo, r_hi = shipped.ratio_range
    ratio = np.linspace(r_lo - 0.01, r_hi + 0.001, 100_003)  # several blocks, a ragged last one
    est = shipped.invert(ratio, 0.005)
    ok = est.flag == Flag.OK
    assert np.all(np.diff(est.modulus_kpa[ok]) >= 0)
    one = [shipped.invert(ratio[i:i + 1], 0.005) for i in range(0, ratio.size, 9973)]
    got = np.array([e.modulus_kpa[0] for e in one])
    np.testing.assert_array_equal(got, est.modulus_kpa[::9973])
    assert calibrated_curve.CHUNK < ratio.size
