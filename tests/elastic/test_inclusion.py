"""Tests of the reference's layer with a buried inclusion (tests/elastic/inclusion.py)."""

import numpy as np
import pytest

from tests.elastic.inclusion import (
    LayerMesh,
    layer_with_inclusion,
    layer_with_modulus_field,
    sphere_field,
)


@pytest.mark.parametrize("outer", ["array", "free"])
def test_uniform_layer_has_uniform_pressure(outer):
    """No inclusion (inclusion modulus = background): p = E d / T at every face node and the
    contrast is 1; a wrong pressure recovery or a stray constraint would show as a profile."""
    uniform = layer_with_inclusion(1.0, inclusion_modulus_kpa=6.0, outer=outer)
    assert np.allclose(uniform.pressure_kpa, 6.0 * 0.1 / 12.0, rtol=1e-9)
    assert uniform.contrast == pytest.approx(1.0, abs=1e-9)
    assert uniform.taxel_contrast(1.0) == pytest.approx(1.0, abs=1e-9)
    assert uniform.total_n * 1e3 == pytest.approx(np.pi * 120.0**2 * 6.0 * 0.1 / 12.0, rel=1e-9)


def test_uniform_layer_on_a_winkler_face_is_a_series_spring():
    k = 24.0 / 2.6
    layer = layer_with_modulus_field(lambda r, z: np.full_like(r, 6.0), 12.0, 60.0,
                                     face="winkler", face_stiffness_kpa_per_mm=k)
    assert np.allclose(layer.pressure_kpa, 0.1 / (12.0 / 6.0 + 1 / k), rtol=1e-9)


def test_profile_integrates_to_the_probe_force():
    layer = layer_with_inclusion(2.0)
    r = layer.r_mm[-1]
    assert layer.disc_average_kpa(r) * np.pi * r**2 * 1e-3 == pytest.approx(layer.total_n,
                                                                           rel=1e-9)


@pytest.mark.parametrize("depth", [0.0, 1.0, 4.0, 8.0])
def test_contrast_does_not_depend_on_the_domain_or_the_outer_condition(depth):
    wide = layer_with_inclusion(depth)
    assert wide.far_pressure_kpa == pytest.approx(6.0 * 0.1 / 12.0, rel=1e-4)
    for other in (layer_with_inclusion(depth, domain_radius_mm=60.0),
                  layer_with_inclusion(depth, outer="free")):
        assert other.contrast == pytest.approx(wide.contrast, rel=1e-4)


def test_contrast_falls_with_depth_below_one_millimetre():
    contrasts = [layer_with_inclusion(d).contrast for d in (1.0, 2.0, 4.0, 6.0, 8.0)]
    assert contrasts == sorted(contrasts, reverse=True) and contrasts[-1] > 1.1
    # at the face the axis sees less than at 1 mm: the load gathers at the inclusion's rim
    at_face = layer_with_inclusion(0.0)
    rim = np.interp(2.9, at_face.r_mm, at_face.pressure_kpa) / at_face.far_pressure_kpa
    assert at_face.contrast < contrasts[0] and rim > at_face.contrast


@pytest.mark.slow
@pytest.mark.parametrize("depth", [0.0, 4.0])
def test_mesh_convergence_of_the_contrast(depth):
    """Nested refinement: order near 2 at depth, and the default mesh within 0.3 %."""
    values = [layer_with_inclusion(depth, mesh=LayerMesh(subdivide=s)).contrast for s in (1, 2, 4)]
    d1, d2 = values[1] - values[0], values[2] - values[1]
    order = np.log2(d1 / d2)
    assert order > 1.5
    assert abs(values[0] / (values[2] + d2 / (2**order - 1)) - 1) < 3e-3


def test_a_sphere_sees_less_than_the_cylinder_around_it():
    """A general field: a sphere of radius 1.5 mm inside the cylinder R 1.5, H 3 at 2 mm."""
    cylinder = layer_with_inclusion(2.0, radius_mm=1.5)
    sphere = layer_with_modulus_field(sphere_field(1.5, 2.0, 60.0, 6.0), 12.0, 120.0,
                                      r_breaks=(1.5,), z_breaks=(2.0, 5.0))
    assert 1.0 < sphere.contrast < cylinder.contrast


def test_bad_inclusion_is_a_clear_error():
    with pytest.raises(ValueError, match="do not fit"):
        layer_with_inclusion(10.0)
    with pytest.raises(ValueError, match="inclusion_modulus_kpa must be positive"):
        layer_with_inclusion(1.0, inclusion_modulus_kpa=-1.0)
    with pytest.raises(ValueError, match="outside the domain"):
        layer_with_inclusion(1.0).disc_average_kpa(500.0)
