"""Softness classes: thresholds, flags, hysteresis, class files."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.errors import FileFormatError, InvalidValueError
from feedback.classes import SoftnessClasses, load_classes
from feedback.types import NO_CLASS, Flag
from resources import resource_path

OK = Flag.OK


@pytest.fixture
def classes():
    return SoftnessClasses(("soft", "firm", "hard"), np.array([10.0, 50.0]), hysteresis=0.1)


def test_shipped_classes_run_soft_to_hard():
    c = load_classes()
    assert c.names[0] == "very soft" and c.names[c.hardest] == "hard"
    assert np.all(np.diff(c.thresholds_kpa) > 0)
    assert len(c.thresholds_kpa) == len(c.names) - 1
    assert all(c.basis), "every class says what it rests on"


def test_thresholds_without_history(classes):
    m = np.array([[0.5, 9.99, 10.0], [49.9, 50.0, 1e4]])
    out = classes.classify(m, np.zeros(m.shape, np.int8))
    assert out.dtype == np.int8 and out.shape == m.shape
    assert out.tolist() == [[0, 0, 1], [1, 2, 2]]


def test_not_ok_flags_have_no_class(classes):
    m = np.array([np.nan, np.nan, np.nan, 20.0])
    flag = np.array([Flag.NO_READING, Flag.SOFTER_THAN_MEASURABLE, Flag.STIFFER_THAN_MEASURABLE, OK], np.int8)
    assert classes.classify(m, flag).tolist() == [NO_CLASS, NO_CLASS, NO_CLASS, 1]
    # A previous class does not survive a lost reading.
    assert classes.classify(m, flag, previous=np.array([1, 1, 1, 1], np.int8)).tolist() == [-1, -1, -1, 1]


def test_hysteresis_keeps_a_class_inside_the_widened_band(classes):
    # Near the 10 kPa boundary: band is 9..11 kPa.
    m = np.array([10.5, 10.9, 11.1, 9.5, 9.1, 8.9])
    prev = np.array([0, 0, 0, 1, 1, 1], np.int8)
    assert classes.classify(m, np.zeros(6, np.int8), prev).tolist() == [0, 0, 1, 1, 1, 0]
    # A big jump is never held back, and NO_CLASS previous means no history.
    m = np.array([100.0, 1.0, 10.5])
    prev = np.array([0, 2, NO_CLASS], np.int8)
    assert classes.classify(m, np.zeros(3, np.int8), prev).tolist() == [2, 0, 1]


def test_a_noisy_taxel_on_a_boundary_does_not_flicker(classes):
    rng = np.random.default_rng(1)
    series = 10.0 * (1 + 0.03 * rng.standard_normal(500))  # 3% noise around the 10 kPa boundary
    flags = np.zeros(1, np.int8)
    raw = [int(classes.classify(series[i:i + 1], flags)[0]) for i in range(series.size)]
    held, prev = [], None
    for i in range(series.size):
        prev = classes.classify(series[i:i + 1], flags, prev)
        held.append(int(prev[0]))
    assert np.count_nonzero(np.diff(raw)) > 50
    assert np.count_nonzero(np.diff(held)) <= 1


def test_bad_arguments(classes):
    with pytest.raises(InvalidValueError, match="previous"):
        classes.classify(np.ones(3), np.zeros(3, np.int8), previous=np.ones(2, np.int8))
    with pytest.raises(InvalidValueError, match="previous"):
        classes.classify(np.ones(2), np.zeros(2, np.int8), previous=np.array([0, 7], np.int8))
    with pytest.raises(InvalidValueError, match="thresholds_kpa"):
        SoftnessClasses(("a", "b", "c"), np.array([5.0, 1.0]))
    with pytest.raises(InvalidValueError, match="hysteresis"):
        SoftnessClasses(("a", "b"), np.array([5.0]), hysteresis=1.5)


GOOD = resource_path("softness.toml").read_text()


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("upper_kpa = 30.0", "upper_kpa = 5.0"), "class[1].upper_kpa"),
    (lambda t: t.replace("upper_kpa = 10.0", 'upper_kpa = "ten"'), "class[0].upper_kpa"),
    (lambda t: t.replace('name = "firm"', 'name = "soft"'), "class[2].name"),
    (lambda t: t.replace("hysteresis = 0.10", "hysteresis = 2"), "hysteresis"),
    (lambda t: t.replace("format =", "fmt ="), "format"),
    (lambda t: t.replace("[[class]]", "[[klass]]"), "class"),
    (lambda t: t.replace("[[class]]", "[[class]"), "not valid TOML"),
])
def test_malformed_class_file_names_the_field(tmp_path, edit, field):
    path = tmp_path / "classes.toml"
    path.write_text(edit(GOOD))
    with pytest.raises(FileFormatError) as info:
        load_classes(path)
    assert field in str(info.value) and str(path) in str(info.value)

moduli = st.lists(st.floats(min_value=0.1, max_value=1e4, allow_nan=False), min_size=1, max_size=50)


@settings(max_examples=60, deadline=None)
@given(moduli, st.lists(st.integers(min_value=-1, max_value=2), min_size=50, max_size=50))
def test_hysteresis_properties(values, history):
    m = np.array(values)
    ok = np.zeros(m.size, np.int8)
    prev = np.array(history[: m.size], np.int8)
    c = SoftnessClasses(("soft", "firm", "hard"), np.array([10.0, 50.0]), hysteresis=0.1)
    raw = c.classify(m, ok)
    held = c.classify(m, ok, prev)
    # Own class as history changes nothing; with no hysteresis history is irrelevant.
    np.testing.assert_array_equal(c.classify(m, ok, raw), raw)
    none = SoftnessClasses(c.names, c.thresholds_kpa, hysteresis=0.0)
    np.testing.assert_array_equal(none.classify(m, ok, prev), none.classify(m, ok))
    # A held class is the raw one or the previous one, and never more than one class away.
    assert np.all((held == raw) | (held == prev))
    assert np.all(np.abs(held.astype(int) - raw) <= 1)


@pytest.mark.parametrize("seed", range(5))
def test_classify_hops_equals_classify_hop_by_hop(seed):
    rng = np.random.default_rng(seed)
    c = SoftnessClasses(("very soft", "soft", "firm", "hard"), np.array([5.0, 20.0, 80.0]), hysteresis=0.15)
    k, shape = 30, (4, 6)
    # moduli wandering across the thresholds and their hysteresis bands, some flagged
    m = np.exp(rng.normal(np.log(20.0), 1.2, (k, *shape)) + np.cumsum(rng.normal(0, 0.2, (k, *shape)), axis=0))
    m[rng.random(m.shape) < 0.05] = np.nan
    flag = np.where(rng.random(m.shape) < 0.15, int(Flag.NO_READING), int(OK)).astype(np.int8)
    first = rng.integers(-1, 4, shape).astype(np.int8)
    for previous in (None, first):
        expected, prev = [], previous
        for i in range(k):
            prev = c.classify(m[i], flag[i], prev)
            expected.append(prev)
        got = c.classify_hops(m, flag, previous)
        assert got.dtype == np.int8 and got.shape == m.shape
        np.testing.assert_array_equal(got, np.stack(expected))


def test_classify_hops_checks_previous(classes):
    with pytest.raises(InvalidValueError, match="previous"):
        classes.classify_hops(np.ones((2, 3)), np.zeros((2, 3), np.int8), previous=np.ones(2, np.int8))
    with pytest.raises(InvalidValueError, match="previous"):
        classes.classify_hops(np.ones((2, 2)), np.zeros((2, 2), np.int8), previous=np.array([0, 7], np.int8))


@pytest.mark.parametrize("seed", range(20))
def test_classify_hops_with_a_few_taxels_in_a_hysteresis_band_equals_hop_by_hop(seed):
    # most taxels steady far from any threshold (no hysteresis to apply), a few hovering across one
    rng = np.random.default_rng(seed)
    c = SoftnessClasses(("very soft", "soft", "firm", "hard"), np.array([5.0, 20.0, 80.0]), hysteresis=0.15)
    k, shape = int(rng.integers(1, 45)), (5, 3)
    m = np.full((k, *shape), 40.0) * np.exp(rng.normal(0, 0.01, (k, *shape)))
    hover = rng.random(shape) < 0.2
    m[:, hover] = 20.0 * np.exp(rng.normal(0, 0.1, (k, int(hover.sum()))))
    flag = np.where(rng.random(m.shape) < 0.03, int(Flag.NO_READING), int(OK)).astype(np.int8)
    previous = rng.integers(-1, 4, shape).astype(np.int8) if seed % 2 else None
    expected, prev = [], previous
    for i in range(k):
        prev = c.classify(m[i], flag[i], prev)
        expected.append(prev)
    np.testing.assert_array_equal(c.classify_hops(m, flag, previous), np.stack(expected))
