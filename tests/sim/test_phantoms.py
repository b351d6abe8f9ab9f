"""Phantom files: the schema, validation with one line naming the key, shipped phantoms."""

import numpy as np
import pytest

from devices.errors import FileFormatError, FileValueError, InvalidValueError
from sim.phantoms import load_phantom, parse_phantom, shipped_phantoms

GOOD = """
name = "test-disc"
description = "one hard disc"
thickness_mm = 3.0
size_mm = [60.0, 30.0]
modulus_kpa = 6.0
[[inclusions]]
shape = "disc"
center_mm = [20.0, 5.0]
radius_mm = 3.0
modulus_kpa = 60.0
"""


def write(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_issue_schema_loads_and_paints(tmp_path):
    p = load_phantom(write(tmp_path, GOOD))
    assert p.name == "test-disc" and p.thickness_mm == 3.0 and p.size_mm == (60.0, 30.0)
    m = p.modulus_at([20.0, 22.9, 23.1, 40.0, -1.0, 61.0], [5.0, 5.0, 5.0, 20.0, 5.0, 5.0])
    assert m[:4].tolist() == [60.0, 60.0, 6.0, 6.0]
    assert np.isnan(m[4:]).all()


def test_modulus_at_is_vectorised_and_broadcasts():
    p = load_phantom("liver-with-tumour")
    x, y = np.meshgrid(np.linspace(0, 60, 61), np.linspace(0, 30, 31), indexing="ij")
    m = p.modulus_at(x, y, 0.0)
    assert m.shape == (61, 31)
    assert set(np.unique(m)) == {6.0, 60.0}


def test_ellipse_and_vessel_shapes_and_pulse(tmp_path):
    text = """
name = "shapes"
thickness_mm = 3.0
size_mm = [60.0, 30.0]
modulus_kpa = 5.0
[[inclusions]]
shape = "ellipse"
center_mm = [15.0, 15.0]
semi_axes_mm = [8.0, 2.0]
angle_deg = 90.0
modulus_kpa = 50.0
[[inclusions]]
shape = "vessel"
center_mm = [40.0, 15.0]
width_mm = 4.0
angle_deg = 90.0
modulus_kpa = 30.0
pulse_hz = 1.0
pulse_kpa = 10.0
"""
    p = load_phantom(write(tmp_path, text))
    # ellipse rotated 90 degrees: long axis along y
    assert p.modulus_at(15.0, 22.0) == 50.0 and p.modulus_at(19.0, 15.0) == 5.0
    # vessel along y through x = 40, 4 mm wide
    assert p.modulus_at(41.9, 2.0) == 35.0 and p.modulus_at(42.1, 2.0) == 5.0
    t = np.array([0.0, 0.25, 0.75])  # mean, systole, diastole
    assert p.modulus_at(40.0, 15.0, t) == pytest.approx([35.0, 40.0, 30.0])
    assert p.pulsing


def test_later_inclusion_wins_where_they_overlap(tmp_path):
    text = GOOD + """
[[inclusions]]
shape = "disc"
center_mm = [20.0, 5.0]
radius_mm = 1.0
modulus_kpa = 100.0
"""
    p = load_phantom(write(tmp_path, text))
    assert p.modulus_at(20.0, 5.0) == 100.0 and p.modulus_at(22.0, 5.0) == 60.0


def test_shipped_phantoms_load():
    names = shipped_phantoms()
    for needed in ["liver-with-tumour", "bowel-segment", "artery-under-fat", "breast-carcinoma",
                   *(f"rubber-sample-{i}" for i in range(1, 7))]:
        assert needed in names
    for name in names:
        p = load_phantom(name)
        assert p.description, f"{name} must say what its moduli rest on"
    assert load_phantom("artery-under-fat").pulsing


@pytest.mark.parametrize("edit, key, error", [
    (lambda t: t.replace('modulus_kpa = 6.0\n', ''), "modulus_kpa", FileFormatError),
    (lambda t: t.replace('thickness_mm = 3.0\n', ''), "thickness_mm", FileFormatError),
    (lambda t: t.replace('radius_mm = 3.0\n', ''), "inclusions[0].radius_mm", FileFormatError),
    (lambda t: t + 'colour = "red"\n', "inclusions[0].colour", FileFormatError),
    (lambda t: 'colour = "red"\n' + t, "colour", FileFormatError),
    (lambda t: t.replace('thickness_mm = 3.0', 'thickness_mm = -3.0'), "thickness_mm", InvalidValueError),
    (lambda t: t.replace('size_mm = [60.0, 30.0]', 'size_mm = [60.0, -30.0]'), "size_mm", InvalidValueError),
    (lambda t: t.replace('modulus_kpa = 6.0', 'modulus_kpa = -6.0'), "modulus_kpa", InvalidValueError),
    (lambda t: t.replace('modulus_kpa = 60.0', 'modulus_kpa = -60.0'), "inclusions[0].modulus_kpa", InvalidValueError),
    (lambda t: t.replace('radius_mm = 3.0', 'radius_mm = -3.0'), "inclusions[0].radius_mm", InvalidValueError),
    (lambda t: t.replace('radius_mm = 3.0', 'radius_mm = "big"'), "inclusions[0].radius_mm", FileFormatError),
    (lambda t: t.replace('"disc"', '"star"'), "inclusions[0].shape", InvalidValueError),
    (lambda t: t.replace('size_mm = [60.0, 30.0]', 'size_mm = [60.0]'), "size_mm", FileFormatError),
    # absurd magnitudes made NaN counts (a RuntimeWarning and garbage int16), not an error
    (lambda t: t.replace('modulus_kpa = 6.0', 'modulus_kpa = 1e308'), "modulus_kpa", InvalidValueError),
    (lambda t: t.replace('size_mm = [60.0, 30.0]', 'size_mm = [1e308, 30.0]'), "size_mm", InvalidValueError),
    (lambda t: t.replace('thickness_mm = 3.0', 'thickness_mm = 1e308'), "thickness_mm", InvalidValueError),
])
def test_bad_phantom_files_give_one_line_naming_the_key(tmp_path, edit, key, error):
    path = write(tmp_path, edit(GOOD))
    with pytest.raises(error) as info:
        load_phantom(path)
    message = str(info.value)
    assert "\n" not in message
    assert f"'{key}'" in message
    assert str(path) in message


def test_not_toml_and_unknown_names(tmp_path):
    with pytest.raises(FileFormatError, match="not valid TOML"):
        load_phantom(write(tmp_path, "name = ["))
    with pytest.raises(InvalidValueError, match="no-such-tissue"):
        load_phantom("no-such-tissue")
    with pytest.raises(FileFormatError, match="missing.toml"):
        load_phantom(str(tmp_path / "missing.toml"))


def test_a_directory_or_device_is_not_called_missing(tmp_path):
    with pytest.raises(FileFormatError, match="is a directory"):
        load_phantom(str(tmp_path))
    with pytest.raises(FileFormatError, match="not a regular file"):
        load_phantom("/dev/null")
    with pytest.raises(FileFormatError, match="no such file"):
        load_phantom(str(tmp_path / "missing.toml"))


SHAPE_EXAMPLES = {
    "disc": {"radius_mm": 3.0},
    "ellipse": {"semi_axes_mm": [6.0, 2.0], "angle_deg": 30.0},
    "vessel": {"width_mm": 4.0, "angle_deg": 80.0},
    "sphere": {"radius_mm": 1.4},
}


def _buried(**inclusion):
    return parse_phantom({"name": "b", "thickness_mm": 12.0, "size_mm": [60.0, 30.0], "modulus_kpa": 6.0,
                          "inclusions": [{"shape": "disc", "center_mm": [30.0, 15.0], "radius_mm": 3.0,
                                          "modulus_kpa": 60.0, **inclusion}]})


def test_an_inclusion_may_lie_below_the_surface_and_the_modulus_follows_depth():
    p = _buried(depth_mm=4.0, height_mm=3.0)
    z = np.array([0.0, 3.9, 4.1, 6.9, 7.1, 11.9])
    assert list(p.modulus_at(30.0, 15.0, depth_mm=z)) == [6.0, 6.0, 60.0, 60.0, 6.0, 6.0]
    assert p.modulus_at(30.0, 15.0) == 6.0  # the surface the pillars press is background
    assert p.inclusions[0].contains(30.0, 15.0)  # its outline (what a mark is scored on) is the disc
    whole = _buried()  # no depth: from the face through the sheet, as before depths existed
    assert list(whole.modulus_at(30.0, 15.0, depth_mm=z)) == [60.0] * 6
    ball = parse_phantom({"name": "s", "thickness_mm": 8.0, "size_mm": [60.0, 30.0], "modulus_kpa": 6.0,
                          "inclusions": [{"shape": "sphere", "center_mm": [30.0, 15.0], "radius_mm": 2.0,
                                          "modulus_kpa": 60.0, "depth_mm": 1.0}]})
    assert list(ball.modulus_at(30.0, 15.0, depth_mm=np.array([0.9, 1.1, 4.9, 5.1]))) == [6.0, 60.0, 60.0, 6.0]
    assert ball.modulus_at(31.9, 15.0, depth_mm=3.0) == 60.0 and ball.modulus_at(31.9, 15.0, depth_mm=1.5) == 6.0


@pytest.mark.parametrize("keys, message", [
    ({"depth_mm": 12.0}, "inclusions[0].depth_mm' must be less than the sheet's thickness_mm (12 mm)"),
    ({"depth_mm": -1.0}, "inclusions[0].depth_mm' must be in [0, 1e+06] mm"),
    ({"depth_mm": 10.0, "height_mm": 3.0}, "inclusions[0].height_mm' puts the inclusion's far side at 13 mm"),
    ({"height_mm": 0.0}, "inclusions[0].height_mm' must be in (0, 1e+06] mm"),
])
def test_a_depth_or_height_outside_the_sheet_is_one_line_naming_the_key(keys, message):
    with pytest.raises(FileValueError) as e:
        _buried(**keys)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_every_registered_shape_loads_and_agrees_with_itself():
    """A new shape must get an example here; contains, edge and centre distances must agree."""
    from sim.shapes import SHAPES

    assert set(SHAPES) == set(SHAPE_EXAMPLES)
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 60, 4000), rng.uniform(0, 30, 4000)
    for name, keys in SHAPE_EXAMPLES.items():
        p = parse_phantom({"name": name, "thickness_mm": 3.0, "size_mm": [60.0, 30.0], "modulus_kpa": 5.0,
                           "inclusions": [{"shape": name, "center_mm": [30.0, 15.0], "modulus_kpa": 50.0,
                                           **keys}]})
        inc = p.inclusions[0]
        assert inc.shape.name == name and inc.contains(30.0, 15.0)
        inside = inc.contains(x, y)
        edge = inc.edge_distance_mm(x, y)
        assert inside.any() and (~inside).any()
        assert np.all(edge[inside] == 0.0) and np.all(edge[~inside] > 0.0)
        assert np.all(inc.centre_distance_mm(x, y) >= edge - 1e-9)
        assert inc.shape.extent_mm > 0
        # the modulus map paints exactly the points the outline contains, half-way through the solid
        middle = inc.depth_mm + inc.height_mm / 2
        np.testing.assert_array_equal(p.modulus_at(x, y, depth_mm=middle) == 50.0, inside)


def test_a_thickness_gradient_changes_the_thickness_linearly_from_the_centre():
    p = parse_phantom({"name": "g", "thickness_mm": 6.0, "size_mm": [40.0, 20.0], "modulus_kpa": 8.0,
                       "thickness_gradient": [0.05, -0.1]})
    assert p.thickness_at(20.0, 10.0) == pytest.approx(6.0)
    assert p.thickness_at(30.0, 10.0) == pytest.approx(6.5) and p.thickness_at(20.0, 15.0) == pytest.approx(5.5)
    assert p.thinnest_mm == pytest.approx(6.0 - 1.0 - 1.0) and p.thickest_mm == pytest.approx(8.0)
    assert p.modulus_at(39.0, 1.0, depth_mm=7.9) == 8.0  # tissue down to its thickest
    assert _buried().thickness_gradient == (0.0, 0.0)


@pytest.mark.parametrize("gradient, message", [
    ([0.3, 0.0], "key 'thickness_gradient' thins the sheet to 0 mm at a corner (thickness_mm 6 mm at its centre)"),
    ([2.0, 0.0], "key 'thickness_gradient' must hold two numbers in [-1, 1] mm/mm"),
    ([0.1], "key 'thickness_gradient' must be a pair of numbers"),
])
def test_a_thickness_gradient_that_empties_the_sheet_is_one_line_naming_the_key(gradient, message):
    with pytest.raises(FileFormatError) as e:
        parse_phantom({"name": "g", "thickness_mm": 6.0, "size_mm": [40.0, 20.0], "modulus_kpa": 8.0,
                       "thickness_gradient": gradient})
    assert message in str(e.value) and "\n" not in str(e.value)
