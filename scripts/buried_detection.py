"""How deep a buried lump the pressure-contrast channel finds on a device, against independent elasticity.

For lumps (shape, radius, modulus) in uniform tissue (modulus, thickness) at depths 1-10 mm below the
face, off the taxel grid, with the jaw of the device file near them:

- ``wide``: the independent axisymmetric solution's contrast (tests/elastic, a wide compliant face
  of the sensor's own stiffness; a disc of the lump's height; for a sphere, a disc of its diameter):
  what elasticity allows with no jaw edge;
- ``peak``: the pipeline's pressure contrast (``feedback.pressure_contrast``, on the reference the
  pipeline uses: the calibration's uniform pattern, or ``--fitted-rim``) of the simulator's loads
  on this jaw (sim/contact.py), the device's noise added, and its significance ``z`` (log contrast
  over its standard error; the alert needs ``z_on``);
- ``found``: whether the buried-lump alert raises on 40 such hops (a surface reading as the
  background's, as the ratio reads on a 1 mm face), and ``err``: its centre's distance from the lump's.

The first series are those the thresholds were set with (6 kPa, 14 mm); the rest (``--unseen``) are
other radii, backgrounds, thicknesses, shapes and places on the grid; ``--edge`` lumps at and beyond the
jaw's edges and corners, where the face cuts the lump's peak off (the alert's centre, fitted with its
uncertainty, may then lie off the face: "at the edge" says beyond which row or column).

    .venv/bin/python scripts/buried_detection.py [--device-file FILE] [--quick] [--unseen | --edge] [--fitted-rim]

Prints a table; docs/pipeline.md ("Pressure contrast") quotes it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedback.alerts import AlertSettings  # noqa: E402
from feedback.calibration import load_calibration  # noqa: E402
from feedback.device_config import load_device_config  # noqa: E402
from feedback.pressure_contrast import ContrastReference, contrast_reference_for  # noqa: E402
from sim.cell import solve_cell  # noqa: E402
from sim.contact import jaw_contact  # noqa: E402
from sim.design import lump_found  # noqa: E402
from sim.forward import face_of  # noqa: E402
from sim.phantoms import parse_phantom  # noqa: E402
from tests.elastic.inclusion import layer_with_inclusion  # noqa: E402

HEIGHT_MM = 3.0
GRASP_N = 6.0
TUNED = [  # (shape, radius mm, lump kPa, background kPa, thickness mm, lump centre mm, jaw centre from it mm)
    ("disc", 2.0, 60.0, 6.0, 14.0, (31.3, 14.6), (-1.2, 0.4)),
    ("disc", 3.0, 60.0, 6.0, 14.0, (31.3, 14.6), (-1.2, 0.4)),
    ("disc", 4.0, 60.0, 6.0, 14.0, (31.3, 14.6), (-1.2, 0.4)),
    ("disc", 3.0, 30.0, 6.0, 14.0, (31.3, 14.6), (-1.2, 0.4)),
    ("disc", 3.0, 120.0, 6.0, 14.0, (31.3, 14.6), (-1.2, 0.4)),
]
UNSEEN = [
    ("disc", 2.5, 80.0, 10.0, 12.0, (27.7, 16.2), (2.35, -0.65)),
    ("disc", 3.5, 40.0, 4.0, 18.0, (33.4, 13.1), (-2.8, 1.45)),
    ("disc", 1.5, 60.0, 6.0, 10.0, (29.2, 15.55), (0.6, -0.3)),
    ("disc", 3.0, 100.0, 15.0, 20.0, (30.45, 14.25), (3.1, 1.1)),
    ("sphere", 2.5, 60.0, 6.0, 16.0, (31.85, 15.3), (-0.45, -1.7)),
]
# lumps at and beyond the jaw's edges and corners (the 16 x 8 mm face spans +-8, +-4 mm about the jaw's
# centre, its outermost taxels' centres +-7.5, +-3.5): never used to choose the location's fit
EDGE = [
    ("disc", 3.0, 50.0, 7.0, 13.0, (30.4, 15.2), (-7.1, 0.3)),     # over the last row
    ("disc", 2.0, 90.0, 12.0, 11.0, (30.4, 15.2), (9.0, -0.6)),    # 1.5 mm beyond row 0's centre
    ("disc", 4.0, 30.0, 5.0, 16.0, (30.4, 15.2), (-1.7, 4.4)),     # 0.9 mm beyond col 0's centre
    ("sphere", 2.5, 70.0, 8.0, 14.0, (30.4, 15.2), (2.2, -3.9)),   # 0.4 mm beyond the last col's centre
    ("disc", 3.0, 60.0, 6.0, 15.0, (30.4, 15.2), (-7.0, -3.2)),    # over the last corner
    ("disc", 2.5, 60.0, 9.0, 12.0, (30.4, 15.2), (8.3, 4.1)),      # beyond the first corner
    ("disc", 3.5, 45.0, 6.0, 17.0, (30.4, 15.2), (-10.2, 0.9)),    # 2.7 mm beyond the last row's centre
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device-file", default=None)
    ap.add_argument("--quick", action="store_true", help="one lump, four depths")
    ap.add_argument("--unseen", action="store_true", help="the lumps the thresholds were not set with")
    ap.add_argument("--edge", action="store_true", help="lumps at and beyond the jaw's edges and corners")
    ap.add_argument("--fitted-rim", action="store_true", help="the reference fitted each hop (no uniform pattern)")
    args = ap.parse_args()
    device = load_device_config(args.device_file)
    face = face_of(device)
    reference = (ContrastReference(device.rows, device.cols) if args.fitted_rim
                 else contrast_reference_for(device, load_calibration().contrast_pattern))
    z_on = AlertSettings().of("buried_lump").z_on
    noise_counts = device.noise_counts_rms[1]
    noise_n = noise_counts * device.newtons_per_count[..., -1] / np.sqrt(25.0)
    series = EDGE if args.edge else UNSEEN if args.unseen else TUNED
    series = series[1:2] if args.quick else series
    depths = (1.0, 2.0, 4.0, 8.0) if args.quick else tuple(float(d) for d in range(1, 11))
    rng = np.random.default_rng(1)
    print(f"device {device.info.device_id}: {device.rows}x{device.cols} at {device.info.pitch_mm:g} mm, "
          f"noise {noise_counts:g} counts rms; reference: {reference.note or 'rim fitted each hop'}; "
          f"alert at z >= {z_on:g}")
    print("| shape | radius (mm) | lump (kPa) | tissue (kPa, mm) | depth (mm) | wide (independent) | "
          "peak on this jaw | z | found | error (mm) | stated +-1 sd (mm) | at the edge |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    p = device.info.pitch_mm
    for shape, radius, modulus, background, thickness, lump_mm, offset in series:
        k_face = float(solve_cell(background, thickness, face.pitch_mm, face.area_ratio,
                                  face.compliant_stiffness_kpa_per_mm).face_kpa_per_mm)
        height = 2 * radius if shape == "sphere" else HEIGHT_MM
        for depth in depths:
            if depth + height > thickness - 1.0:
                continue
            wide = layer_with_inclusion(depth, radius_mm=radius, height_mm=height, inclusion_modulus_kpa=modulus,
                                        background_modulus_kpa=background, thickness_mm=thickness,
                                        face="winkler", face_stiffness_kpa_per_mm=k_face
                                        ).taxel_contrast(face.pitch_mm)
            inclusion = {"shape": shape, "center_mm": list(lump_mm), "radius_mm": radius, "modulus_kpa": modulus,
                         "depth_mm": depth}
            if shape != "sphere":
                inclusion["height_mm"] = HEIGHT_MM
            phantom = parse_phantom({"name": "lump", "thickness_mm": thickness, "size_mm": [60.0, 30.0],
                                     "modulus_kpa": background, "inclusions": [inclusion]})
            jaw = (lump_mm[0] + offset[0], lump_mm[1] + offset[1])
            loads = jaw_contact(phantom, face, jaw).solve().unit_loads()[..., 1] * GRASP_N
            peak, z, hit, centre = lump_found(reference, p, loads, noise_n, background, thickness, rng,
                                              with_z=True)
            cells = f"| {shape} | {radius:g} | {modulus:g} | {background:g}, {thickness:g} | {depth:g} | {wide:.3f} | " \
                    f"{peak:.3f} | {z:.1f} |"
            if hit:
                x = jaw[0] + centre[0] - (device.rows - 1) / 2 * p
                y = jaw[1] + centre[1] - (device.cols - 1) / 2 * p
                print(f"{cells} yes | {np.hypot(x - lump_mm[0], y - lump_mm[1]):.1f} | {centre[2]:.1f} | "
                      f"{'beyond ' + centre[3] if centre[3] else '-'} |", flush=True)
            else:
                print(f"{cells} no | - | - | - |", flush=True)


if __name__ == "__main__":
    main()
