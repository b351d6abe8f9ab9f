"""False alarms of the buried-lump alert on tissue with no lump, through the command line.

Each case is ``palpate simulate`` (the simulator's repeating grasps, ``--duration`` s, or a held grasp)
then ``palpate analyze --json`` of its log, as a user runs them: uniform sheets 2-12 mm, thickness
gradients under a hinged jaw (on the sheet and off its end), the tissue's end, side and corner inside
the jaw, the pulsing artery under fat, a held rubber sample, the steepest wedge a jaw of this face can
close with (its hinge 1 mm behind the face's end), and sheets between the calibration's sheets. Prints
per case the maps analysed, the buried-lump alerts raised (the count that must stay zero), the other
alerts raised, and the largest per-taxel median contrast.

    .venv/bin/python scripts/buried_false_alarms.py [--duration S] [--out-dir DIR]

docs/pipeline.md ("Pressure contrast") quotes it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PALPATE = str(Path(sys.executable).with_name("palpate"))


def sheet(name: str, thickness_mm: float, modulus_kpa: float, size_mm=(60.0, 30.0), gradient=None) -> str:
    text = (f'name = "{name}"\nthickness_mm = {thickness_mm}\nsize_mm = [{size_mm[0]}, {size_mm[1]}]\n'
            f"modulus_kpa = {modulus_kpa}\n")
    return text + (f"thickness_gradient = [{gradient[0]}, {gradient[1]}]\n" if gradient else "")


HINGE_MM = 20.0  # the hinged jaw's hinge behind the face's centre
STEEPEST_HINGE_MM = 9.0  # 1 mm behind the 16 mm face's end: the most wedged a jaw of this face can close
CASES = [  # (name, tissue text or shipped name, jaw position mm, hinge mm (False: parallel jaws), held)
    ("uniform 2 mm, 6 kPa", sheet("u2", 2.0, 6.0), (30.0, 15.0), False, False),
    ("uniform 4 mm, 35 kPa", sheet("u4", 4.0, 35.0), (30.0, 15.0), False, False),
    ("uniform 8 mm, 6 kPa", sheet("u8", 8.0, 6.0), (30.0, 15.0), False, False),
    ("uniform 12 mm, 6 kPa", sheet("u12", 12.0, 6.0), (30.0, 15.0), False, False),
    ("uniform 12 mm, 6 kPa, held", sheet("u12", 12.0, 6.0), (30.0, 15.0), False, True),
    ("gradient 0.12/0.08 on 6 mm, hinged jaw", sheet("g", 6.0, 8.0, (40.0, 20.0), (0.12, 0.08)), (20.0, 10.0),
     True, False),
    ("gradient 0.12/0.08 on 6 mm, hinged, off its end", sheet("g", 6.0, 8.0, (40.0, 20.0), (0.12, 0.08)),
     (3.0, 10.0), True, False),
    ("gradient 0.25 along on 8 mm, parallel", sheet("g2", 8.0, 10.0, (40.0, 20.0), (0.25, 0.0)), (20.0, 10.0),
     False, False),
    ("gradient 0.2/0.1 on 12 mm, hinged", sheet("g3", 12.0, 10.0, (40.0, 24.0), (0.2, 0.1)), (20.0, 12.0),
     True, False),
    ("uniform 16 mm, 10 kPa, jaw off the sheet's middle", sheet("u16", 16.0, 10.0), (36.0, 12.0), False, False),
    ("uniform 20 mm, 15 kPa, jaw off the sheet's middle", sheet("u20", 20.0, 15.0), (33.5, 15.3), False, True),
    ("tissue's end 3 mm inside the jaw", sheet("e", 6.0, 6.0), (5.0, 15.0), False, False),
    ("tissue's side inside the jaw", sheet("s", 6.0, 6.0), (30.0, 1.0), False, False),
    ("tissue's corner inside the jaw", sheet("c", 6.0, 6.0), (5.0, 1.0), False, False),
    ("pulsing artery under fat", "artery-under-fat", (32.0, 15.0), False, False),
    ("rubber sample 1, held", "rubber-sample-1", (30.0, 15.0), False, True),
    # not run before this stop: the steepest wedge, and a sheet between the calibration's sheets in both
    # thickness (6 and 10 mm) and modulus (8 and 20 kPa; 3 and 30 at 10 mm)
    ("uniform 8 mm, 10 kPa, wedged jaw (hinge 9 mm)", sheet("w8", 8.0, 10.0), (30.0, 15.0), STEEPEST_HINGE_MM,
     False),
    ("uniform 8.5 mm, 12 kPa (between the calibration's sheets)", sheet("b8", 8.5, 12.0), (30.0, 15.0), False,
     False),
    ("uniform 17 mm, 70 kPa (between the calibration's sheets), held", sheet("b17", 17.0, 70.0), (30.0, 15.0),
     False, True),
]


def run_case(work: Path, n: int, name, tissue, jaw_mm, hinged, held, duration_s) -> dict:
    args = ["--tissue"]
    if tissue.startswith("name = "):
        path = work / f"case{n}.toml"
        path.write_text(tissue)
        args.append(str(path))
    else:
        args.append(tissue)
    if hinged:
        hinge = HINGE_MM if hinged is True else float(hinged)
        dev = work / f"hinged{hinge:g}.toml"
        dev.write_text((ROOT / "resources" / "devices" / "default.toml").read_text().replace(
            "gap_sd_mm = 0.05", f"gap_sd_mm = 0.05\nhinge_mm = {hinge}"))
        args += ["--device-file", str(dev)]
    if held:
        args.append("--hold")
    log = work / f"case{n}.mcap"
    log.unlink(missing_ok=True)
    subprocess.run([PALPATE, "simulate", *args, "--position-mm", *map(str, jaw_mm), "--duration", str(duration_s),
                    "--seed", str(20 + n), "--out", str(log)], check=True, capture_output=True)
    doc = json.loads(subprocess.run([PALPATE, "analyze", str(log), "--json"], check=True, capture_output=True,
                                    text=True).stdout)
    raised = [a for a in doc["alerts"] if a["state"] == "raised"]
    contrast = [t["pressure_contrast"] for t in doc["taxels"] if t["pressure_contrast"] is not None]
    return {"name": name, "maps": doc.get("maps", doc.get("windows")),
            "buried": sum(a["kind"] == "buried_lump" for a in raised),
            "others": sorted({a["kind"] for a in raised if a["kind"] != "buried_lump"}),
            "peak": max(contrast) if contrast else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out-dir", default=None)
    ap.add_argument("--match", default="", help="only the cases whose name holds this")
    args = ap.parse_args()
    work = Path(args.out_dir or tempfile.mkdtemp(prefix="palpate-fa-"))
    work.mkdir(parents=True, exist_ok=True)
    print("| case | s | buried-lump alerts | other alerts | largest median contrast |\n|---|---|---|---|---|")
    total = 0
    for n, case in enumerate(CASES):
        if args.match not in case[0]:
            continue
        r = run_case(work, n, *case, args.duration)
        total += r["buried"]
        print(f"| {r['name']} | {args.duration:g} | {r['buried']} | {', '.join(r['others']) or '-'} | "
              f"{r['peak']:.3f} |", flush=True)
    print(f"buried-lump alerts on tissue with no lump: {total}")


if __name__ == "__main__":
    main()
