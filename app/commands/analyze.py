"""``palpate analyze``: run the feedback pipeline over a recording, offline."""

from __future__ import annotations

import argparse
import json
import sys


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {n}")
    return n


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="per-taxel median modulus and class (a force-only sensor: forces), alerts and frame statistics",
        description=(
            "Run the feedback pipeline over a Palpate log with the device file and calibration "
            "embedded in it (the shipped defaults when it has none) and report, per taxel, the "
            "median modulus over the run and its softness class, every alert raised and cleared "
            "(at t_s, seconds from the log's first frame), frame statistics, and the force: the "
            "largest grasp force, the contact area and centre of pressure at it, the largest taxel "
            "force. A force-only sensor (one film per taxel) has no modulus or class: its taxels "
            "report the largest force each carried. A progress bar shows on a terminal."
        ),
    )
    p.add_argument("log", metavar="LOG", help="recording to analyse (.mcap)")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    p.add_argument("--alerts", type=_count, default=None, metavar="N",
                   help="print only the first N alerts (default: all; --json always has all)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._logtools import Progress, damage_text, open_log
    from sim.analysis import analyze_recording

    with open_log(args.log) as rec:
        progress = Progress(f"analyze {rec.path.name}")
        try:
            result = analyze_recording(rec, progress)
        finally:
            progress.done()
        if not result["intact"]:
            print(f"palpate analyze: warning: {damage_text(args.log, rec.integrity())}",
                  file=sys.stderr)
        for text in result["calibration_warnings"]:
            print(f"palpate analyze: warning: {text}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
        return 0
    state = ("intact" if result["intact"] else "DAMAGED" if result["complete"]
             else "RECOVERED: not closed")
    more = "" if result["lost_frames_exact"] else " or more"
    print(f"{result['path']}: {result['frames']} frames, {result['duration_s']:.3f} s, "
          f"{result['maps']} windows ({state}; {result['lost_frames']}{more} frames lost); "
          f"device file {result['device_file']}, calibration {result['calibration']}")
    for x in result["losses"][:10]:
        print(f"  lost at {x['time_s']:.3f} s: {x['frames']} frames"
              f"{'' if x['exact'] else ' (estimated)'}: {x['why']}")
    if result["unknown"]:
        print(f"  cannot be known: {result['unknown']}")
    if result.get("thickness"):
        print(f"{result['thickness']['text']} (the moduli are for tissue this thick)")
    if result["force_only"]:
        _print_force_only(result)
    else:
        print(f"thickness law: {result['thickness_law']['summary']}")
        _print_moduli(result)
    print(health_text(result["health"]))
    if result.get("poses") is not None:
        ps = result["poses"]
        print(f"tool poses: {ps['count']} from {', '.join(ps['sources'])}; {ps['readings_with_pose']} of "
              f"{len(ps['readings'])} reading windows have a pose within {ps['tolerance_s']:g} s (--json: "
              "each reading's pose)")
    print(alerts_text(result["alerts"], args.alerts))
    fs, force = result["frame_stats"], result["force"]
    at = force["at_max_grasp"]
    where = (f"; at it {at['contact_area_mm2']:.1f} mm^2 in contact, centre of pressure "
             f"({at['centre_of_pressure_mm'][0]:.1f}, {at['centre_of_pressure_mm'][1]:.1f}) mm"
             if at["centre_of_pressure_mm"][0] is not None else "")
    print(f"frames: {fs['frames']} analysed, {result['lost_frames']}{more} lost, saturated samples "
          f"{fs['saturated_samples']}, gaps {result['gaps']} ({result['missing_frames']} frames "
          "missing), "
          f"max grasp force {fs['max_grasp_force_n']:.2f} N{where}")
    return 0


def _print_force_only(result: dict) -> None:
    """A force-only sensor's taxels: the largest force each carried; no modulus exists to print."""
    from feedback.types import FORCE_ONLY_TEXT

    rows, cols = result["rows"], result["cols"]
    grid = {(t["row"], t["col"]): t for t in result["taxels"]}
    print(f"{FORCE_ONLY_TEXT}.")
    print("peak force per taxel, N (rows along the jaw; '-' none):")
    for r in range(rows):
        cells = [f"{grid[(r, c)]['peak_force_n']:7.3f}" if grid[(r, c)]["peak_force_n"] is not None else "      -"
                 for c in range(cols)]
        print(f"  {r:2d} " + " ".join(cells))
    f = result["force"]
    if f["peak_taxel"] is not None:
        print(f"largest taxel force {f['peak_taxel_force_n']:.3f} N at row {f['peak_taxel'][0]}, col "
              f"{f['peak_taxel'][1]}; largest contact area {f['max_contact_area_mm2']:.1f} mm^2")


def _print_moduli(result: dict) -> None:
    rows, cols = result["rows"], result["cols"]
    grid = {(t["row"], t["col"]): t for t in result["taxels"]}
    print("median modulus, kPa (rows along the jaw; '-' no reading, '~' in contact, too little load to read, "
          "'<' softer, '>' stiffer):")
    for r in range(rows):
        cells = []
        for c in range(cols):
            t = grid[(r, c)]
            if t["modulus_kpa"] is not None:
                cells.append(f"{t['modulus_kpa']:7.1f}")
            else:
                cells.append({"softer than measurable": "      <", "stiffer than measurable": "      >",
                              "in contact, too little load to read": "      ~"}.get(t["flag"], "      -"))
        print(f"  {r:2d} " + " ".join(cells))
    classes: dict[str, int] = {}
    for t in result["taxels"]:
        key = t["class"] or (t["flag"] or "no reading")
        classes[key] = classes.get(key, 0) + 1
    print("classes: " + ", ".join(f"{k} {v}" for k, v in classes.items()))


def health_text(health: dict) -> str:
    """One line of the sensor's health over the log: the taxels found at fault, with their films and when."""
    bad = health["taxels_at_fault"]
    drift = health["max_drift_counts_per_s"]
    tail = "" if drift is None else f"; largest offset drift {drift:g} counts/s"
    if not bad:
        return f"sensor health: no taxel at fault in {health['maps']} windows{tail}"
    named = ", ".join(f"{t['name']} {'+'.join(t['films'])} {'/'.join(t['faults'])} from {t['first_fault_s']:g} s"
                      f" ({100 * t['masked_fraction']:.0f} % masked)" for t in bad[:8])
    more = f" and {len(bad) - 8} more (see --json)" if len(bad) > 8 else ""
    return f"sensor health: {len(bad)} taxels at fault, masked: {named}{more}{tail}"


def alerts_text(alerts: list[dict], limit: int | None = None) -> str:
    """Every alert edge, one a line at its t_s; with ``limit``, the first ones and how many more."""
    raised = sum(1 for a in alerts if a["state"] == "raised")
    lines = [f"alerts: {raised} raised, {len(alerts) - raised} cleared (t_s from the first frame)"]
    shown = alerts if limit is None else alerts[:limit]
    for a in shown:
        t = a["t_s"] if a["t_s"] is not None else float("nan")
        lines.append(f"  {t:9.3f} s {a['state']:7s} {a['kind']}: {a['message']}")
    if len(shown) < len(alerts):
        lines.append(f"  and {len(alerts) - len(shown)} more (see --json)")
    return "\n".join(lines)
