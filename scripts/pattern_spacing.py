"""What the uniform pattern's misfit is made of: interpolation between calibration sheets, or the sheets' own.

The buried-lump threshold is 5 standard errors of the pressure contrast, and the error is floored by the
uniform pattern's misfit (``feedback/uniform_pattern.py``: each sheet left out and interpolated from the
others, in log thickness and log modulus). Two measurements, through the simulator's loads on the shipped
16 x 8 device (no film noise, no grasp cycle, the jaw at a 60 x 30 mm sheet's middle at 6 N):

- **within a sheet**: the shipped calibration's stored shapes (recorded: film noise, the 6 N grasp with
  its 10 Hz squeeze, the equilibration's leftover gains) against the simulator's static loads on the same
  sheets; and the leave-one-out misfit of those static loads at the thickness and modulus the calibration
  read, against the shipped misfit;
- **between sheets**: the leave-one-out misfit of patterns of several sheet grids, and their error on
  sheets between their sheets (the dense grid's sheets not in the pattern, within its range): what a
  grasp on tissue between the calibration's sheets meets, which leave-one-out (at twice the spacing)
  bounds from above.

    .venv/bin/python scripts/pattern_spacing.py

Prints two tables; docs/pipeline.md ("Pressure contrast") quotes them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedback.calibration import load_calibration  # noqa: E402
from feedback.device_config import load_device_config  # noqa: E402
from feedback.uniform_pattern import UniformPattern, plane_columns  # noqa: E402
from sim.contact import jaw_contact  # noqa: E402
from sim.design import UNIFORM_SHEETS  # noqa: E402
from sim.forward import face_of  # noqa: E402
from sim.phantoms import parse_phantom  # noqa: E402

SAMPLE_MODULI_KPA = (1.5, 3.0, 8.0, 20.0, 50.0, 120.0, 300.0)  # scripts/make_sim_calibration.py's
DENSE_MM = (1.5, 2.1, 3.0, 4.2, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 17.0, 20.0)
DENSE_KPA = (1.5, 3.0, 5.0, 8.0, 13.0, 20.0, 32.0, 50.0, 80.0, 120.0, 190.0, 300.0)
GRIDS = {  # name: sheets (thickness mm, modulus kPa)
    "the last stop's 30 (10-20 mm at 3, 30, 150 kPa only)":
        [(t, e) for t in (1.5, 3.0, 6.0) for e in SAMPLE_MODULI_KPA]
        + [(t, e) for t in (10.0, 14.0, 20.0) for e in (3.0, 30.0, 150.0)],
    "6 thicknesses x 7 moduli (42)": [(t, e) for t in (1.5, 3.0, 6.0, 10.0, 14.0, 20.0) for e in SAMPLE_MODULI_KPA],
    "6 thicknesses x 12 moduli (72)": [(t, e) for t in (1.5, 3.0, 6.0, 10.0, 14.0, 20.0) for e in DENSE_KPA],
    "11 thicknesses x 7 moduli (77, shipped)": list(UNIFORM_SHEETS),
    "11 thicknesses x 12 moduli (132)": [(t, e) for t in sorted({t for t, _ in UNIFORM_SHEETS}) for e in DENSE_KPA],
}


def main() -> None:
    face = face_of(load_device_config(None))
    cache: dict[tuple[float, float], np.ndarray] = {}

    def force(t: float, e: float) -> np.ndarray:
        if (t, e) not in cache:
            sheet = parse_phantom({"name": "uniform", "thickness_mm": t, "size_mm": [60.0, 30.0], "modulus_kpa": e})
            cache[(t, e)] = jaw_contact(sheet, face, (30.0, 15.0)).solve().unit_loads()[..., 1] * 6.0
        return cache[(t, e)]

    plane = plane_columns(face.rows, face.cols)

    def shape(f: np.ndarray) -> np.ndarray:
        log_f = np.log(f.ravel())
        beta, *_ = np.linalg.lstsq(plane, log_f, rcond=None)
        return log_f - plane @ beta

    # within a sheet: the shipped (recorded) pattern against the static loads of the same sheets
    shipped = load_calibration().contrast_pattern
    static = [force(t, e) for t, e in UNIFORM_SHEETS]
    stored = np.tensordot(shipped.weights, shipped.components, axes=(1, 0)).reshape(shipped.sheets, -1)
    # each simulated sheet's stored one: of those the ratio read at its modulus (within 3 %), the same rank in
    # thickness (a soft sheet's jaw gap reads below its thickness, nearer the next thinner sheet's)
    moduli = sorted({e for _, e in UNIFORM_SHEETS})
    group = np.array([int(np.argmin(np.abs(np.log(e / np.array(moduli))))) for e in shipped.modulus_kpa])
    pairs = []
    for g, e in enumerate(moduli):
        mine = sorted((t, n) for n, (t, e2) in enumerate(UNIFORM_SHEETS) if e2 == e)
        stored_here = sorted(np.flatnonzero(group == g), key=lambda b: shipped.thickness_mm[b])
        assert len(mine) == len(stored_here), "the shipped pattern is not of sim.design's sheets"
        pairs += [(n, int(b)) for (_t, n), b in zip(mine, stored_here, strict=True)]
    assert len({b for _, b in pairs}) == shipped.sheets, "the shipped pattern is not of sim.design's sheets"
    diff = np.stack([shape(static[a]) - stored[b] for a, b in pairs])
    per_taxel = np.sqrt((diff * diff).mean(axis=0))
    at_read = UniformPattern.from_forces([static[a] for a, _ in pairs],
                                         [shipped.thickness_mm[b] for _, b in pairs],
                                         [shipped.modulus_kpa[b] for _, b in pairs], face.pitch_mm)
    print(f"within a sheet ({shipped.sheets} sheets of the shipped calibration):")
    print(f"- recorded minus static shape, per taxel rms over the sheets: {100 * np.median(per_taxel):.2f} % median, "
          f"{100 * per_taxel.max():.2f} % most")
    print(f"- leave-one-out misfit: recorded (shipped) {100 * np.median(shipped.misfit):.2f} % median, "
          f"{100 * shipped.misfit.max():.2f} % most; static loads at the thicknesses and moduli read "
          f"{100 * np.median(at_read.misfit):.2f} % / {100 * at_read.misfit.max():.2f} %")
    print()
    print("| sheets | leave-one-out misfit, median / worst taxel | between the sheets: sheets | per-taxel rms, "
          "median / worst | worst single | over 8 mm thick: per-taxel rms, median / worst |")
    print("|---|---|---|---|---|---|")
    dense = [(t, e) for t in DENSE_MM for e in DENSE_KPA]
    for name, sheets in GRIDS.items():
        pattern = UniformPattern.from_forces([force(t, e) for t, e in sheets], [t for t, _ in sheets],
                                             [e for _, e in sheets], face.pitch_mm)
        lo = np.log(np.min(sheets, axis=0))
        hi = np.log(np.max(sheets, axis=0))
        between = [(t, e) for t, e in dense if (t, e) not in sheets
                   and np.all((np.log([t, e]) >= lo) & (np.log([t, e]) <= hi))]
        errors = np.stack([shape(force(t, e)) - pattern.shape_at(np.array([t]), np.array([e]))[0].ravel()
                           for t, e in between])
        rms = np.sqrt((errors * errors).mean(axis=0))
        thick = np.array([t >= 8.0 for t, _ in between])
        rms_thick = np.sqrt((errors[thick] ** 2).mean(axis=0)) if thick.any() else np.full(1, np.nan)
        print(f"| {name} | {100 * np.median(pattern.misfit):.2f} / {100 * pattern.misfit.max():.2f} % | "
              f"{len(between)} | {100 * np.median(rms):.2f} / {100 * rms.max():.2f} % | "
              f"{100 * np.abs(errors).max():.2f} % | {100 * np.median(rms_thick):.2f} / {100 * rms_thick.max():.2f} % |",
              flush=True)


if __name__ == "__main__":
    main()
