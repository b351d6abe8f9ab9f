"""How deep the buried-lump alert reaches on the shipped calibration, and that sheets between its sheets stay quiet.

The shipped calibration's uniform pattern was measured on 77 sheets (11 thicknesses 1.5-20 mm at 7 moduli
1.5-300 kPa, scripts/make_sim_calibration.py): its misfit, the threshold's floor, is 3x lower than the 30
sheets' before it, and the robust fit's scale is capped no lower than 0.5 % (it was 1 %, above the old
misfit), so that a deep lump's own broad bump no longer counts as the hop's scatter (docs/pipeline.md,
"Pressure contrast"). The simulator's loads, with the device's noise, through the pipeline's contrast and
the alert (``sim.design.lump_found``, as scripts/buried_detection.py). What would catch a wrong answer:
the 30-sheet calibration or the 1 % cap misses both lumps (z 4.1-4.6: the 3 mm disc stopped at 8 mm,
the 2 mm one at 7); a centre that is the taxels' centroid or on the wrong axis misses the 2 mm; a pattern
not looked up at the grasp's thickness and modulus, or a misfit under-stated, raises a lump on uniform
sheets between its own.
"""

from __future__ import annotations

import numpy as np
import pytest

from feedback.calibration import load_calibration
from feedback.device_config import load_device_config
from feedback.pressure_contrast import contrast_reference_for
from sim.contact import jaw_contact
from sim.design import lump_found
from sim.forward import face_of
from sim.phantoms import parse_phantom

LUMP_MM, JAW_MM = (31.3, 14.6), (30.1, 15.0)  # as scripts/buried_detection.py's tuned series


@pytest.fixture(scope="module")
def setup():
    device = load_device_config(None)
    reference = contrast_reference_for(device, load_calibration().contrast_pattern)
    assert reference.pattern is not None and reference.pattern.sheets == 77, reference.note
    noise_n = device.noise_counts_rms[1] * device.newtons_per_count[..., -1] / 5.0
    return device, face_of(device), reference, noise_n


def _loads(face, tissue, jaw_mm, inclusion=None):
    phantom = parse_phantom({"name": "t", "size_mm": [60.0, 30.0], **tissue,
                             "inclusions": [inclusion] if inclusion else []})
    return jaw_contact(phantom, face, jaw_mm).solve().unit_loads()[..., 1] * 6.0


@pytest.mark.parametrize("radius_mm, depth_mm", [(3.0, 9.0), (3.0, 10.0), (2.0, 8.0)])
def test_a_lump_past_the_old_depth_is_found_and_placed_within_2_mm(setup, radius_mm, depth_mm):
    device, face, reference, noise_n = setup
    loads = _loads(face, {"thickness_mm": 14.0, "modulus_kpa": 6.0}, JAW_MM,
                   {"shape": "disc", "center_mm": list(LUMP_MM), "radius_mm": radius_mm, "modulus_kpa": 60.0,
                    "depth_mm": depth_mm, "height_mm": 3.0})
    _peak, hit, centre = lump_found(reference, device.info.pitch_mm, loads, noise_n, 6.0, 14.0,
                                    np.random.default_rng(2))
    assert hit, f"a {radius_mm:g} mm disc {depth_mm:g} mm deep was not found"
    p = device.info.pitch_mm
    x = JAW_MM[0] + centre[0] - (device.rows - 1) / 2 * p
    y = JAW_MM[1] + centre[1] - (device.cols - 1) / 2 * p
    assert np.hypot(x - LUMP_MM[0], y - LUMP_MM[1]) <= 2.0, centre
    assert centre[3] is None  # on the face


@pytest.mark.parametrize("thickness_mm, modulus_kpa", [(11.0, 5.0), (9.0, 32.0), (18.0, 13.0), (5.0, 190.0)])
def test_a_sheet_between_the_calibrations_sheets_raises_no_lump(setup, thickness_mm, modulus_kpa):
    device, face, reference, noise_n = setup
    loads = _loads(face, {"thickness_mm": thickness_mm, "modulus_kpa": modulus_kpa}, (30.0, 15.0))
    peak, hit, _centre = lump_found(reference, device.info.pitch_mm, loads, noise_n, modulus_kpa, thickness_mm,
                                    np.random.default_rng(3))
    assert not hit, f"a uniform {thickness_mm:g} mm, {modulus_kpa:g} kPa sheet raised a buried lump ({peak:.3f}x)"
