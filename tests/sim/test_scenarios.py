"""Training scenarios and scoring (no Qt)."""

import math

import pytest

from devices.errors import FileFormatError, InvalidValueError
from sim.scenarios import (
    TrainingSession,
    load_scenario,
    parse_scenario,
    score_marks,
    shipped_scenarios,
)

PHANTOM = """
name = "two-targets"
thickness_mm = 3.0
size_mm = [60.0, 30.0]
modulus_kpa = 6.0
[[inclusions]]
shape = "disc"
center_mm = [15.0, 15.0]
radius_mm = 3.0
modulus_kpa = 60.0
[[inclusions]]
shape = "vessel"
center_mm = [45.0, 15.0]
width_mm = 4.0
angle_deg = 90.0
modulus_kpa = 40.0
[[inclusions]]
shape = "ellipse"
center_mm = [30.0, 5.0]
semi_axes_mm = [4.0, 2.0]
modulus_kpa = 20.0
"""


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def scenario(tmp_path):
    (tmp_path / "phantom.toml").write_text(PHANTOM)
    path = tmp_path / "scenario.toml"
    path.write_text('name = "test"\ntissue = "phantom.toml"\ntargets = [0, 1]\ntolerance_mm = 2.0\n')
    return load_scenario(path)


def test_shipped_scenarios_load():
    names = shipped_scenarios()
    assert len(names) >= 4
    for name in names:
        s = load_scenario(name)
        assert s.targets and s.description


def test_perfect_marks_score_all_hits_with_zero_error(scenario):
    clock = FakeClock()
    session = TrainingSession(scenario, clock=clock)
    session.grasp(15.0, 15.0)
    clock.now += 42.5
    session.mark(15.0, 15.0)
    session.mark(45.0, 3.0)  # anywhere on the vessel's axis is exact
    score = session.reveal()
    assert (score.hits, score.misses, score.false_marks) == (2, 0, 0)
    assert score.localisation_error_mm == pytest.approx(0.0)
    assert score.time_taken_s == pytest.approx(42.5)
    assert score.grasps == 1


def test_miss_false_mark_and_localisation_error(scenario):
    session = TrainingSession(scenario, clock=FakeClock())
    session.mark(16.0, 16.0)  # near the disc: error sqrt 2
    session.mark(30.0, 5.0)  # on the ellipse, which is not a target: a false mark
    score = session.reveal()
    assert (score.hits, score.misses, score.false_marks) == (1, 1, 1)
    assert score.localisation_error_mm == pytest.approx(math.sqrt(2))
    assert score.false_mark_indices == (1,)
    found = {t.index: t.found for t in score.targets}
    assert found == {0: True, 1: False}


def test_tolerance_counts_from_the_edge(scenario):
    near = score_marks(scenario, [(15.0 + 3.0 + 1.9, 15.0)])  # 1.9 mm outside the disc's edge
    far = score_marks(scenario, [(15.0 + 3.0 + 2.1, 15.0)])
    assert near.hits == 1 and near.localisation_error_mm == pytest.approx(4.9)
    assert far.hits == 0 and far.false_marks == 1 and math.isnan(far.localisation_error_mm)


def test_two_marks_on_one_target_give_one_hit_and_one_false_mark(scenario):
    score = score_marks(scenario, [(15.5, 15.0), (14.0, 15.0)])
    assert (score.hits, score.false_marks) == (1, 1)
    assert score.localisation_error_mm == pytest.approx(0.5)  # the better mark is the hit


def test_each_target_pairs_with_its_own_mark(scenario):
    # a mark between the two targets could go either way; pairing must still find both
    score = score_marks(scenario, [(45.0, 15.0), (16.0, 15.0)])
    assert score.hits == 2


def test_no_marks_all_missed_and_json(scenario):
    score = score_marks(scenario, [])
    assert (score.hits, score.misses, score.false_marks) == (0, 2, 0)
    d = score.as_dict()
    assert d["localisation_error_mm"] is None and d["misses"] == 2


def test_session_closes_at_reveal_and_unmark(scenario):
    session = TrainingSession(scenario, clock=FakeClock())
    session.mark(1.0, 1.0)
    session.mark(15.0, 15.0)
    session.unmark(0)
    assert len(session.marks) == 1
    first = session.reveal()
    assert first.hits == 1 and session.reveal() is first
    with pytest.raises(InvalidValueError, match="revealed"):
        session.mark(2.0, 2.0)
    with pytest.raises(InvalidValueError):
        TrainingSession(scenario).unmark(3)


def test_session_builds_a_simulator_for_its_phantom(scenario):
    session = TrainingSession(scenario)
    sim = session.simulator(position_mm=(15.0, 15.0))
    assert sim.phantom is scenario.phantom
    assert sim.generate(5).shape == (5, *sim.info.shape)


def test_ellipse_edge_distance(scenario):
    ellipse = scenario.phantom.inclusions[2]
    assert ellipse.edge_distance_mm(30.0, 5.0) == 0.0
    assert ellipse.edge_distance_mm(36.0, 5.0) == pytest.approx(2.0, abs=1e-3)
    assert ellipse.edge_distance_mm(30.0, 10.0) == pytest.approx(3.0, abs=1e-3)


@pytest.mark.parametrize("text, key", [
    ('tissue = "liver-with-tumour"\n', "name"),
    ('name = "x"\n', "tissue"),
    ('name = "x"\ntissue = "liver-with-tumour"\ncolour = 1\n', "colour"),
    ('name = "x"\ntissue = "liver-with-tumour"\ntargets = [5]\n', "targets"),
    ('name = "x"\ntissue = "liver-with-tumour"\ntolerance_mm = -1.0\n', "tolerance_mm"),
])
def test_bad_scenarios_name_the_key(tmp_path, text, key):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises((FileFormatError, InvalidValueError)) as info:
        load_scenario(path)
    assert f"'{key}'" in str(info.value) and "\n" not in str(info.value)


def test_parse_scenario_unknown_tissue():
    with pytest.raises(InvalidValueError, match="nope"):
        parse_scenario({"name": "x", "tissue": "nope"})
