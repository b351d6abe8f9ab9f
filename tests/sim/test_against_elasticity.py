"""The simulator's contact model against the elastic solution written apart from it (tests/elastic).

The simulator solves a taxel's cell by a Dini series and the tissue across the jaw by 3D hexahedra;
the reference is axisymmetric finite elements (B-bar quads) that import nothing of the project. What
would catch a wrong answer: a lost factor in the layer's mode stiffness (the ratio would drift with
modulus and pitch), the wrong thin-layer limit (the paper's lam law instead of the membrane limit),
a face of the wrong stiffness or an element that locks (the buried lump's contrast would be off).
A check that the simulator agrees with the pipeline's own calibrated curve is not this check.
"""

import numpy as np
import pytest

from sim.cell import TISSUE_POISSON, solve_cell
from sim.contact import FaceGeometry, JawContact
from sim.phantoms import parse_phantom
from tests.elastic.cell import cell_solution, lam_law_ratio, thin_layer_ratio
from tests.elastic.inclusion import layer_with_inclusion

A, EC, TC = 11.6, 24.0, 2.6


def simulator_ratio(modulus, thickness, pitch, nu=TISSUE_POISSON):
    return float(solve_cell(modulus, thickness, pitch, A, EC / TC, nu).force_ratio)


@pytest.mark.slow
@pytest.mark.parametrize("pitch", [1.0, 3.0, 10.0, 30.0])
def test_the_taxel_cell_matches_independent_elasticity_within_3_percent(pitch):
    worst = 0.0
    for modulus in (5.0, 35.0, 150.0):
        for thickness in (1.0, 4.0, 8.0):
            ref = cell_solution(modulus, thickness, pitch, area_ratio=A, compliant_modulus_kpa=EC,
                                compliant_thickness_mm=TC).force_ratio
            got = simulator_ratio(modulus, thickness, pitch)
            worst = max(worst, abs(got / ref - 1))
            assert got == pytest.approx(ref, rel=0.03), (modulus, thickness, pitch, got, ref)
    assert worst < 0.005  # measured 0.07-0.2 %: the two methods agree far inside the 3 % asked


def test_both_reach_the_same_thin_layer_limit_and_the_lam_law_only_without_poisson():
    # pillars 85 mm across under 1 mm of tissue
    for modulus in (5.0, 35.0):
        membrane = thin_layer_ratio(modulus, 1.0, A, EC, TC, TISSUE_POISSON)
        assert simulator_ratio(modulus, 1.0, 300.0) == pytest.approx(membrane, rel=0.01)
        assert membrane > 1.04 * lam_law_ratio(modulus, 1.0, A, EC, TC)  # not the paper's law at nu = 0.49
        assert simulator_ratio(modulus, 1.0, 300.0, nu=0.0) == pytest.approx(
            lam_law_ratio(modulus, 1.0, A, EC, TC), rel=0.01)


@pytest.mark.slow
def test_a_buried_lumps_face_pressure_matches_independent_elasticity():
    # a 60 kPa cylinder (r 2.5, h 2.5 mm) in 6 kPa tissue 8 mm thick on a face of 24 x 24 taxels at 1 mm,
    # the tissue cut to the face; the reference: the same layer on the same face stiffness, axisymmetric
    n, t, r, h = 24, 8.0, 2.5, 2.5
    face = FaceGeometry(n, n, 1.0, A, EC, TC)
    k = float(solve_cell(6.0, t, 1.0, A, EC / TC).face_kpa_per_mm)  # the face the pillars make
    for depth in (1.0, 4.0):
        phantom = parse_phantom({"name": "b", "thickness_mm": t, "size_mm": [float(n), float(n)],
                                 "modulus_kpa": 6.0, "inclusions": [
                                     {"shape": "disc", "center_mm": [12.0, 12.0], "radius_mm": r,
                                      "modulus_kpa": 60.0, "depth_mm": depth, "height_mm": h}]})
        total = JawContact(phantom, face, (12.0, 12.0)).solve().total_n_per_mm
        rim = np.r_[total[0, :], total[-1, :], total[:, 0], total[:, -1]]
        got = total[11:13, 11:13].mean() / np.median(rim)
        ref = layer_with_inclusion(depth, radius_mm=r, height_mm=h, thickness_mm=t,
                                   domain_radius_mm=n / np.sqrt(np.pi), face="winkler",
                                   face_stiffness_kpa_per_mm=k, outer="free").taxel_contrast(1.0)
        # measured: 2.137 against 2.198 at 1 mm, 1.563 against 1.569 at 4 mm
        assert got == pytest.approx(ref, rel=0.06), (depth, got, ref)
        assert got > 1.3
