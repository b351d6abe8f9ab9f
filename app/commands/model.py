"""``palpate model``: the 2D sensor model's force ratio against lam."""

from __future__ import annotations

import argparse
import json
import math


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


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
    p.add_argument("--elements", type=int, default=None, metavar="N",
                   help="elements per region (default: converged; 1 is the paper's model)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--demo", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(handler=run)


def run(args) -> int:
    from feedback.model import DEFAULT_ELEMENTS_PER_REGION, solve_sensor

    n = args.elements if args.elements is not None else DEFAULT_ELEMENTS_PER_REGION
    sol = solve_sensor(args.lam, args.area_ratio, args.flexibility, n)
    if args.json:
        print(json.dumps({
            "lambda": sol.lam.tolist(),
            "force_ratio": sol.force_ratio.tolist(),
            "rigid_reaction": sol.rigid_reaction.tolist(),
            "compliant_reaction": sol.compliant_reaction.tolist(),
        }))
        return 0
    if args.demo:
        print("Palpate demo: the paper's sensor (A = 11.6) pressed by a rigid probe.")
    print(f"area ratio A = {sol.area_ratio:g}, flexibility kappa = {sol.flexibility:g}, "
          f"{sol.elements_per_region} elements per region")
    print(f"{'lambda':>10} {'force ratio':>12} {'rigid':>8} {'compliant':>10}")
    for lam, fr, r, c in zip(sol.lam, sol.force_ratio, sol.rigid_reaction, sol.compliant_reaction, strict=True):
        print(f"{lam:10.4g} {fr:12.6f} {r:8.4f} {c:10.4f}")
    return 0
