"""``palpate classify``: force ratios -> modulus estimate, interval, softness class and flag."""

from __future__ import annotations

import json
import math

from app.commands._common import finite_arg

_ratio = finite_arg(0.0, 1.0)  # a force ratio, and its standard error, lie in [0, 1]
_se = _ratio
_thickness = finite_arg(0.0, 1000.0, lo_open=True, what="mm")
_thickness_sd = finite_arg(0.0, 1000.0, what="mm")


def register(sub) -> None:
    p = sub.add_parser(
        "classify",
        help="force ratios -> tissue modulus with an interval and a softness class",
        description=(
            "Invert the calibrated force-ratio curve for each ratio (ratios off the measurable "
            "range are flagged, never extrapolated) and classify the modulus with the softness "
            "classes. The interval always carries the calibration's own uncertainty (its residual "
            "scatter, the error of its scale, widening beyond its softest and stiffest samples); "
            "--ratio-se adds the ratio's measurement error, --thickness-sd-mm the thickness's."
        ),
    )
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration file (default: the shipped resources/calibration/default.toml)")
    p.add_argument("--classes", metavar="FILE", default=None,
                   help="softness classes file (default: the shipped resources/softness.toml)")
    p.add_argument("--ratio", type=_ratio, nargs="+", required=True, metavar="R",
                   help="force ratios (rigid-part force / total force), each in [0, 1]")
    p.add_argument("--ratio-se", type=_se, nargs="+", default=None, metavar="SE",
                   help="standard error of the ratios: one value for all, or one per ratio (default 0)")
    p.add_argument("--thickness-mm", type=_thickness, default=None, metavar="T",
                   help="thickness of the tissue the ratios were measured on (default: the calibration's "
                        "reference thickness)")
    p.add_argument("--thickness-sd-mm", type=_thickness_sd, default=0.0, metavar="SD",
                   help="standard uncertainty of that thickness, mm (default 0)")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md) instead of a table")
    p.set_defaults(handler=run)


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run(args) -> int:
    import numpy as np

    from devices.errors import InvalidValueError
    from feedback.calibration import load_calibration
    from feedback.classes import load_classes
    from feedback.reading import read_modulus
    from feedback.types import Flag

    ratio = np.array(args.ratio)
    se = np.zeros(ratio.shape)
    if args.ratio_se is not None:
        if len(args.ratio_se) not in (1, ratio.size):
            raise InvalidValueError(
                f"--ratio-se takes one value or one per --ratio ({ratio.size}), got {len(args.ratio_se)}")
        se = np.broadcast_to(np.array(args.ratio_se), ratio.shape)
    curve = load_calibration(args.calibration)
    classes = load_classes(args.classes)
    law = curve.thickness_law
    thickness = law.reference_thickness_mm if args.thickness_mm is None else args.thickness_mm
    est = read_modulus(curve, ratio, se, thickness_mm=thickness, thickness_sd_mm=args.thickness_sd_mm)
    cls = classes.classify(est.modulus_kpa, est.flag)
    rows = [
        {
            "ratio": float(r),
            "modulus_kpa": _num(m),
            "modulus_lo_kpa": _num(lo),
            "modulus_hi_kpa": _num(hi),
            "class": classes.name(int(c)),
            "flag": Flag(int(f)).text,
            "extrapolated": bool(x),
            "thickness_mm": thickness,
            "thickness_law": law.kind,
        }
        for r, m, lo, hi, c, f, x in zip(ratio, est.modulus_kpa, est.lo_kpa, est.hi_kpa, cls, est.flag,
                                         est.extrapolated, strict=True)
    ]
    if args.json:
        print(json.dumps(rows, allow_nan=False))
        return 0
    lo_e, hi_e = curve.modulus_range_kpa
    print(f"calibration: {curve.source or args.calibration} (measurable {lo_e:.4g} - {hi_e:.4g} kPa at "
          f"{law.reference_thickness_mm:g} mm); tissue {thickness:g} +- {args.thickness_sd_mm:g} mm; "
          "intervals 95 %, with the calibration's uncertainty")
    print(f"thickness law: {law.describe()}")
    print(f"{'ratio':>7} {'modulus kPa':>12} {'interval kPa':>21}  class")
    for row in rows:
        if row["flag"]:
            print(f"{row['ratio']:7.4f} {'':>12} {'':>21}  ({row['flag']})")
        else:
            print(f"{row['ratio']:7.4f} {row['modulus_kpa']:12.2f} "
                  f"{row['modulus_lo_kpa']:10.2f}-{row['modulus_hi_kpa']:<10.2f}  {row['class']}"
                  + ("  (extrapolated beyond the calibration's samples)" if row["extrapolated"] else ""))
    return 0
