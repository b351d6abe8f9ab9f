"""``palpate design``: what a sensor design can feel, for its device file's geometry, through the simulator."""

from __future__ import annotations

import json

from app.commands._common import finite_arg

_kpa = finite_arg(0.01, 1e5, lo_open=True, what="kPa")
_mm = finite_arg(0.0, 1e3, lo_open=True, what="mm")
_n = finite_arg(0.0, 1000.0, lo_open=True, what="N")


def register(sub) -> None:
    p = sub.add_parser(
        "design",
        help="what a device file's sensor can feel: ratio curves, sensing depths, smallest lumps",
        description=(
            "For the geometry a device file describes (pitch, pillars, annuli, array, films' noise), "
            "through the simulator's contact model and the pipeline's own channels: the force ratio "
            "against modulus and against thickness, each channel's sensing depth (the force ratio: the "
            "depth holding 95 %% of the pillars' pattern's strain energy; the pressure contrast: the "
            "deepest reference lump the buried-lump alert finds on this jaw), and the smallest inclusion "
            "of --inclusion-kpa in --background-kpa that each channel finds at depths 1-10 mm, with the "
            "noise the device file states ([films] noise_counts_rms, default 1 count). Takes a minute "
            "or two: every depth and radius is a solve of the tissue under the jaw."
        ),
    )
    p.add_argument("--device", required=True, metavar="FILE", help="the device file to report on")
    p.add_argument("--background-kpa", type=_kpa, default=6.0, help="the tissue's modulus (default 6, liver)")
    p.add_argument("--inclusion-kpa", type=_kpa, default=60.0, help="the inclusion's modulus (default 60)")
    p.add_argument("--thickness-mm", type=_mm, default=14.0, help="the tissue's thickness (default 14)")
    p.add_argument("--radius-mm", type=_mm, default=3.0,
                   help="the reference lump's radius for the pressure contrast's sensing depth (default 3)")
    p.add_argument("--height-mm", type=_mm, default=3.0, help="every inclusion's height (default 3)")
    p.add_argument("--depths-mm", type=_mm, nargs="+", default=None, metavar="D",
                   help="depths of the inclusion's top to report (default 1 2 ... 10)")
    p.add_argument("--radii-mm", type=_mm, nargs="+", default=None, metavar="R",
                   help="inclusion radii to try, smallest first (default 1 1.5 2 3 4 5)")
    p.add_argument("--force-n", type=_n, default=6.0, help="the grasp force (default 6)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--plot", metavar="PNG", default=None, help="also draw the report's four panels to PNG")
    p.set_defaults(handler=run)


def run(args) -> int:
    from feedback.device_config import load_device_config
    from sim.design import DEFAULT_DEPTHS_MM, DEFAULT_RADII_MM, design_report

    device = load_device_config(args.device)  # a bad device file: one line naming it
    report = design_report(device, background_kpa=args.background_kpa, inclusion_kpa=args.inclusion_kpa,
                           thickness_mm=args.thickness_mm, radius_mm=args.radius_mm, height_mm=args.height_mm,
                           depths_mm=tuple(args.depths_mm or DEFAULT_DEPTHS_MM),
                           radii_mm=tuple(args.radii_mm or DEFAULT_RADII_MM), grasp_n=args.force_n)
    if args.plot:
        from app.design_plot import write_design_plot

        write_design_plot(report, args.plot)
    d = report.as_dict()
    if args.json:
        print(json.dumps(d, allow_nan=False, default=_null))
        return 0
    dev, s, det = d["device"], d["sensing_depth_mm"], d["detection"]
    print(f"{dev['id']}: {dev['rows']}x{dev['cols']} taxels at {dev['pitch_mm']:g} mm, pillar radius "
          f"{dev['pillar_radius_mm']:.3f} mm (A = {dev['area_ratio']:.3g}), annuli {dev['compliant_kpa_per_mm']:.3g} "
          f"kPa/mm, total-film noise {dev['noise_counts_rms']:g} counts = {1e3 * dev['total_force_noise_n_per_hop']:.3g}"
          f" mN a hop")
    fr = d["force_ratio_vs_modulus"]
    pick = [0, 6, 12, 18, 24]
    print(f"force ratio at {fr['thickness_mm']:g} mm: " + ", ".join(
        f"{fr['modulus_kpa'][i]:.3g} kPa {fr['force_ratio'][i]:.3f}" for i in pick))
    ft = d["force_ratio_vs_thickness"]
    for e, row in zip(ft["modulus_kpa"], ft["force_ratio"], strict=True):
        print(f"force ratio at {e:g} kPa against thickness {ft['thickness_mm'][0]:g}-{ft['thickness_mm'][-1]:g} mm: "
              f"{row[0]:.3f} .. {row[-1]:.3f} (first over last {row[0] / row[-1]:.3f})")
    deep = s["pressure_contrast"]
    print(f"sensing depth: force ratio {s['force_ratio']:.3f} mm (95 % of its pattern's energy); pressure contrast "
          + (f"{deep:g} mm" if deep is not None else "none found")
          + f" (a {args.radius_mm:g} mm lump of {args.inclusion_kpa:g} kPa in {args.background_kpa:g} kPa, "
            f"{args.thickness_mm:g} mm thick)")
    print("smallest inclusion found (radius, mm):")
    print(f"{'depth (mm)':>11} {'force ratio':>12} {'pressure':>9}")
    for depth, a, b in zip(det["depths_mm"], det["smallest_radius_mm"]["force_ratio"],
                           det["smallest_radius_mm"]["pressure_contrast"], strict=True):
        print(f"{depth:11g} {_r(a):>12} {_r(b):>9}")
    return 0


def _r(x) -> str:
    return "none" if x is None else f"{x:g}"


def _null(x):
    return None
