"""``palpate design`` detects with the reference the pipeline has: the shipped calibration's uniform
pattern was measured on the sheets ``sim.design`` simulates for a device's geometry, and is the one the
shipped device's pipeline uses. A design report on other sheets (or a pipeline on no pattern) would
report depths the detector does not reach."""

import numpy as np

from feedback.calibration import load_calibration
from feedback.pressure_contrast import contrast_reference_for
from sim import defaults
from sim.design import UNIFORM_SHEETS


def test_the_shipped_pattern_is_of_the_sheets_design_simulates():
    pattern = load_calibration().contrast_pattern
    assert pattern is not None and pattern.sheets == len(UNIFORM_SHEETS)
    read = sorted(zip(pattern.thickness_mm, pattern.modulus_kpa, strict=True))
    for (t, e), (t_read, e_read) in zip(sorted(UNIFORM_SHEETS), read, strict=True):
        # as the pipeline read them: the jaw gap a soft sheet's squeezed thickness (and the encoder's offset,
        # within its 0.05 mm sd), the ratio within 3 %
        assert 0.85 * t <= t_read <= t + 0.15 and abs(np.log(e_read / e)) < 0.03


def test_the_shipped_device_uses_the_pattern():
    ref = contrast_reference_for(defaults.device_config(), load_calibration().contrast_pattern)
    assert ref.pattern is not None and "uniform pattern of 77 sheets" in ref.note
