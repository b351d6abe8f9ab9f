"""How deep a buried lump the pressure-contrast channel finds on a device, against independent elasticity.

For cylindrical lumps (radius, modulus) in 6 kPa tissue 14 mm thick at depths 1-10 mm below the face,
off the taxel grid, with the jaw of the device file centred near them:

- ``wide``: the independent axisymmetric solution's contrast (tests/elastic, a wide compliant face
  of the sensor's own stiffness): what elasticity allows with no jaw edge;
- ``peak``: the pipeline's pressure contrast (``feedback.pressure_contrast``) of the simulator's loads
  on this jaw (sim/contact.py), the device's noise added;
- ``found``: whether the buried-lump alert raises on 40 such hops (a surface reading as the
  background's, as the ratio reads on a 1 mm face), and ``err``: its centre's distance from the lump's.

    .venv/bin/python scripts/buried_detection.py [--device-file FILE] [--quick]

Prints a table; docs/pipeline.md ("Pressure contrast") quotes it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedback.device_config import load_device_config  # noqa: E402
from sim.cell import solve_cell  # noqa: E402
from sim.contact import jaw_contact  # noqa: E402
from sim.design import lump_found  # noqa: E402
from sim.forward import face_of  # noqa: E402
from sim.phantoms import parse_phantom  # noqa: E402
from tests.elastic.inclusion import layer_with_inclusion  # noqa: E402

BACKGROUND_KPA, THICKNESS_MM, HEIGHT_MM = 6.0, 14.0, 3.0
LUMP_MM = (31.3, 14.6)
JAW_OFFSET_MM = (-1.2, 0.4)  # the jaw's centre from the lump's: off the grid, off centre
GRASP_N = 6.0


def found(device, loads_n: np.ndarray, noise_n: np.ndarray, rng) -> tuple[float, bool, float]:
    """(peak contrast, alert raised, its centre's distance from the lump's centre in mm)."""
    peak, hit, centre = lump_found(device.rows, device.cols, device.info.pitch_mm, loads_n, noise_n, BACKGROUND_KPA,
                                   rng)
    if not hit:
        return peak, False, float("nan")
    p = device.info.pitch_mm
    jaw = (LUMP_MM[0] + JAW_OFFSET_MM[0], LUMP_MM[1] + JAW_OFFSET_MM[1])
    x = jaw[0] + centre[0] - (device.rows - 1) / 2 * p
    y = jaw[1] + centre[1] - (device.cols - 1) / 2 * p
    return peak, True, float(np.hypot(x - LUMP_MM[0], y - LUMP_MM[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device-file", default=None)
    ap.add_argument("--quick", action="store_true", help="one lump size, four depths")
    args = ap.parse_args()
    device = load_device_config(args.device_file)
    face = face_of(device)
    k_face = float(solve_cell(BACKGROUND_KPA, THICKNESS_MM, face.pitch_mm, face.area_ratio,
                              face.compliant_stiffness_kpa_per_mm).face_kpa_per_mm)
    noise_counts = device.noise_counts_rms[1]
    noise_n = noise_counts * device.newtons_per_count[..., -1] / np.sqrt(25.0)
    series = [(3.0, 60.0)] if args.quick else [(2.0, 60.0), (3.0, 60.0), (4.0, 60.0), (3.0, 30.0), (3.0, 120.0)]
    depths = (1.0, 2.0, 4.0, 8.0) if args.quick else (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
    rng = np.random.default_rng(1)
    print(f"device {device.info.device_id}: {device.rows}x{device.cols} at {device.info.pitch_mm:g} mm, "
          f"noise {noise_counts:g} counts rms; tissue {BACKGROUND_KPA:g} kPa, {THICKNESS_MM:g} mm; "
          f"face {k_face:.1f} kPa/mm")
    print("| radius (mm) | lump (kPa) | depth (mm) | wide (independent) | peak on this jaw | found | error (mm) |")
    print("|---|---|---|---|---|---|---|")
    for radius, modulus in series:
        for depth in depths:
            wide = layer_with_inclusion(depth, radius_mm=radius, height_mm=HEIGHT_MM, inclusion_modulus_kpa=modulus,
                                        background_modulus_kpa=BACKGROUND_KPA, thickness_mm=THICKNESS_MM,
                                        face="winkler", face_stiffness_kpa_per_mm=k_face
                                        ).taxel_contrast(face.pitch_mm)
            phantom = parse_phantom({
                "name": "lump", "thickness_mm": THICKNESS_MM, "size_mm": [60.0, 30.0], "modulus_kpa": BACKGROUND_KPA,
                "inclusions": [{"shape": "disc", "center_mm": list(LUMP_MM), "radius_mm": radius,
                                "modulus_kpa": modulus, "depth_mm": depth, "height_mm": HEIGHT_MM}]})
            jaw = (LUMP_MM[0] + JAW_OFFSET_MM[0], LUMP_MM[1] + JAW_OFFSET_MM[1])
            loads = jaw_contact(phantom, face, jaw).solve().unit_loads()[..., 1] * GRASP_N
            peak, hit, err = found(device, loads, noise_n, rng)
            print(f"| {radius:g} | {modulus:g} | {depth:g} | {wide:.3f} | {peak:.3f} | {'yes' if hit else 'no'} | "
                  f"{err:.1f} |" if hit else
                  f"| {radius:g} | {modulus:g} | {depth:g} | {wide:.3f} | {peak:.3f} | no | - |", flush=True)


if __name__ == "__main__":
    main()
