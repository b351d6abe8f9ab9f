"""The pressure contrast's misfit on uniform sheets with a thickness gradient: the pattern looked up at the
thickness under the jaw's centre (the pipeline's) against one read at each taxel's own local thickness.

Each sheet (no lump) is the simulator's loads on the shipped device's parallel jaw at the sheet's middle, no
noise; the contrast is ``feedback.pressure_contrast`` on the shipped calibration's pattern, at the measured
(centre) thickness; "local" replaces the looked-up pattern, taxel by taxel, by the pattern at that taxel's
true thickness (an oracle: the pipeline does not know the gradient). Prints the largest and smallest contrast
and the rms of its log; the misfit the buried-lump alert's threshold must clear.

    .venv/bin/python scripts/gradient_pattern_misfit.py

docs/pipeline.md ("Pressure contrast") quotes it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedback.calibration import load_calibration  # noqa: E402
from feedback.device_config import load_device_config  # noqa: E402
from feedback.pressure_contrast import ContrastReference, pressure_contrast  # noqa: E402
from sim.contact import jaw_contact  # noqa: E402
from sim.forward import face_of  # noqa: E402
from sim.phantoms import parse_phantom  # noqa: E402
from sim.taxel_field import taxel_positions_mm  # noqa: E402

SHEETS = [  # thickness at the middle (mm), modulus (kPa), gradient (mm per mm along, across)
    (8.0, 10.0, (0.25, 0.0)), (8.0, 10.0, (0.3, 0.0)), (6.0, 8.0, (0.12, 0.08)), (12.0, 10.0, (0.2, 0.1)),
    (10.0, 20.0, (0.0, 0.3)), (6.0, 6.0, (-0.2, 0.0)), (14.0, 30.0, (0.3, 0.15)),
]


class _AtLocalThickness:
    """The calibration's pattern, each taxel read at its own thickness ``local_mm (rows, cols)``."""

    def __init__(self, pattern, local_mm: np.ndarray):
        self._pattern, self._local = pattern, local_mm

    def __getattr__(self, name):
        return getattr(self._pattern, name)

    def shape_at(self, thickness_mm, modulus_kpa):
        n = self._local.size
        every = self._pattern.shape_at(self._local.ravel(), np.full(n, float(np.ravel(modulus_kpa)[0])))
        own = every.reshape(n, -1)[np.arange(n), np.arange(n)].reshape(self._local.shape)
        return np.broadcast_to(own, (np.size(thickness_mm), *own.shape)).copy()


def main() -> None:
    device = load_device_config(None)
    face = face_of(device)
    pattern = load_calibration().contrast_pattern
    print("| sheet (mm, kPa) | gradient | at the centre's thickness: max / min, rms | at each taxel's: max / min, rms |")
    print("|---|---|---|---|")
    for t, e, g in SHEETS:
        size = (40.0, 24.0)
        sheet = parse_phantom({"name": "g", "thickness_mm": t, "size_mm": list(size), "modulus_kpa": e,
                               "thickness_gradient": list(g)})
        jaw = (size[0] / 2, size[1] / 2)
        loads = jaw_contact(sheet, face, jaw).solve().unit_loads()[..., 1] * 6.0
        local = sheet.thickness_at(*taxel_positions_mm(device.info, *jaw))
        cells = []
        for pat in (pattern, _AtLocalThickness(pattern, local)):
            reference = ContrastReference(device.rows, device.cols, pat)
            c = pressure_contrast(reference, loads[None], loads[None] > 0, 0.0, np.full((1, *loads.shape), e),
                                  np.array([float(sheet.thickness_at(*jaw))])).contrast[0]
            cells.append(f"{np.nanmax(c):.3f} / {np.nanmin(c):.3f}, {100 * np.sqrt(np.nanmean(np.log(c) ** 2)):.2f} %")
        print(f"| {t:g}, {e:g} | {g[0]:g}, {g[1]:g} | {cells[0]} | {cells[1]} |", flush=True)


if __name__ == "__main__":
    main()
