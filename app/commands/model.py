"""``palpate model``: the 2D sensor model's force ratio against lam."""

from __future__ import annotations

import json

from app.commands._common import finite_arg, int_arg

_finite = finite_arg()


def register(sub) -> None:
    p = sub.add_parser(
        "model",
        help="force ratio of the 2D sensor model against lam",
        description=(
            "Solve the paper's 2D model (a beam on a two-region Winkler foundation) for the "
            "given lam values and print the force ratio and the normalised reactions."
        ),
    )
    p.add_argument("--area-ratio", type=_finite, default=11.6, metavar="A",
                   help="area ratio A = A_c/A_r of compliant to rigid part (default 11.6, the paper's)")
    p.add_argument("--flexibility", type=_finite, default=0.0, metavar="K",
                   help="dimensionless flexibility kappa = k*L^4/(E*I); 0 is a rigid indenter (default 0)")
    p.add_argument("--lam", type=_finite, nargs="+", metavar="L",
                   default=[0.0, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0],
                   help="values of lam = E_s*T_c/(E_c*T_s)")
    p.add_argument("--elements", type=int_arg(1), default=None, metavar="N",
                   help="elements per region, 1..256 (default: converged; 1 is the paper's model)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="also draw the paper's Fig. 3 (force ratio against lam for several A, rigid "
                        "and flexible) to FILE.png and the calibrated curve against modulus with "
                        "the calibration samples to FILE-calibrated.png")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration file for the --plot curve (default: the shipped one)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from feedback.model import DEFAULT_ELEMENTS_PER_REGION, solve_sensor

    n = args.elements if args.elements is not None else DEFAULT_ELEMENTS_PER_REGION
    sol = solve_sensor(args.lam, args.area_ratio, args.flexibility, n)
    if args.plot:
        for path in plot_figures(args.plot, args.flexibility, n, args.calibration):
            print(f"wrote {path}")
    if args.json:
        print(json.dumps({
            "lambda": sol.lam.tolist(),
            "force_ratio": sol.force_ratio.tolist(),
            "rigid_reaction": sol.rigid_reaction.tolist(),
            "compliant_reaction": sol.compliant_reaction.tolist(),
        }, allow_nan=False))
        return 0
    print(f"area ratio A = {sol.area_ratio:g}, flexibility kappa = {sol.flexibility:g}, "
          f"{sol.elements_per_region} elements per region")
    print(f"{'lambda':>10} {'force ratio':>12} {'rigid':>8} {'compliant':>10}")
    for lam, fr, r, c in zip(sol.lam, sol.force_ratio, sol.rigid_reaction, sol.compliant_reaction, strict=True):
        print(f"{lam:10.4g} {fr:12.6f} {r:8.4f} {c:10.4f}")
    return 0


GEOMETRY_FLEXIBILITY = 12.0 * (1.4 / 3.0) ** 4  # kappa = 12 (L/T_s)^4, L = 1.4 mm, T_s = 3 mm


def plot_figures(path, flexibility: float, elements: int, calibration=None) -> list:
    """Draw Fig. 3 to ``path`` and the calibrated curve to ``<stem>-calibrated.png``; return both paths."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from devices.errors import InvalidValueError
    from feedback.calibration import load_calibration, load_calibration_data
    from resources import resource_path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InvalidValueError(f"--plot must name a .png file, got {str(path)!r}")
    if not path.parent.is_dir():
        raise InvalidValueError(f"--plot: directory {str(path.parent)!r} does not exist")
    curve_path = path.with_name(path.stem + "-calibrated.png")
    kappa = flexibility if flexibility > 0 else GEOMETRY_FLEXIBILITY

    from feedback.model import solve_sensor

    lam = np.geomspace(1e-3, 1e3, 200)
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for area_ratio, colour in zip((1.0, 4.0, 11.6, 30.0), ("C0", "C1", "C2", "C3"), strict=True):
        ax.plot(lam, solve_sensor(lam, area_ratio, 0.0, elements).force_ratio, color=colour,
                label=f"A = {area_ratio:g}, rigid (\u03ba = 0)")
        ax.plot(lam, solve_sensor(lam, area_ratio, kappa, elements).force_ratio, color=colour,
                linestyle="--", label=f"A = {area_ratio:g}, \u03ba = {kappa:.2g}")
    _force_ratio_axes(ax, "\u03bb = E_s T_c / (E_c T_s)", "force ratio (rigid part / total)",
                      "2D model: force ratio against \u03bb (the paper's Fig. 3)")
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

    curve = load_calibration(calibration)
    data = load_calibration_data(resource_path("calibration", "paper-table3.toml"))
    e_lo, e_hi = curve.modulus_range_kpa
    modulus = np.geomspace(max(e_lo / 2, 0.5), min(e_hi, 1e5), 400)
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    ax.plot(modulus, curve.force_ratio(modulus), color="k",
            label=f"calibrated: s = {curve.s_per_kpa:.4g} /kPa, \u03ba = {curve.flexibility:.3g}, A = {curve.area_ratio:g}")
    ax.axvspan(modulus[0], e_lo, color="0.85", label="outside the measurable range")
    for smp in data.samples:
        ax.errorbar(smp.modulus_mid_kpa, smp.force_ratio,
                    xerr=[[smp.modulus_mid_kpa - smp.modulus_lo_kpa], [smp.modulus_hi_kpa - smp.modulus_mid_kpa]],
                    fmt="o", color="C3", capsize=3)
        ax.annotate(smp.sample_id, (smp.modulus_hi_kpa, smp.force_ratio), textcoords="offset points",
                    xytext=(4, -3), fontsize=8)
    ax.plot([], [], "o", color="C3", label="paper's samples (Table 3 ratio, modulus interval)")
    _force_ratio_axes(ax, "tissue modulus E_s (kPa)", "force ratio", "Calibrated force-ratio curve")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(curve_path)
    plt.close(fig)
    return [path, curve_path]


def _force_ratio_axes(ax, xlabel: str, ylabel: str, title: str) -> None:
    """A log x axis, the force ratio 0..1 up, a title and a light grid."""
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
