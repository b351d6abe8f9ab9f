"""Calibrate the simulated 16 x 8 device as a lab would: record rubber sheets, fit, equilibrate.

Writes uniform rubber-sheet phantoms of known modulus at three thicknesses and a
uniform-load sheet for equilibration, records each with ``palpate simulate``
(hold, 10 Hz vibration) on the simulated device (its films differ by a few
percent, as a real array's do), writes the calibration data file that lists the
recordings, and runs ``palpate calibrate`` on it: the equilibration (each film's
gain and time constant, for this device instance) first, then the samples, then
uniform tissue's pressure pattern on the face from the samples' sheets and
thicker ones (the pressure contrast's reference). The recordings stay in the
work directory (``--work``, default a temporary one); the data file is copied to
``resources/calibration/sim-16x8-data.toml`` and the calibration written to
``resources/calibration/default.toml`` (``--out``).

    .venv/bin/python scripts/make_sim_calibration.py
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Sample moduli (kPa) and thicknesses (mm): a lab's rubber sheets, spanning fat to tumour
# (docs/model.md "Softness classes") at three thicknesses, so that the fit measures how the
# ratio depends on thickness (the thickness law) instead of assuming it. Checks use others.
MODULI_KPA = (1.5, 3.0, 8.0, 20.0, 50.0, 120.0, 300.0)
THICKNESSES_MM = (1.5, 3.0, 6.0)
EQUILIBRATION = (30.0, 3.0)  # the uniform-load sheet: kPa, mm
# Uniform tissue's pressure pattern on the face (feedback/uniform_pattern.py): the samples' sheets and
# sheets between and beyond their thicknesses at the samples' moduli, so that the pattern spans the
# thicknesses a buried lump is sought in. Its misfit between sheets is the buried-lump threshold's scale:
# 30 sheets (these thicknesses 10, 14, 20 mm at 3, 30, 150 kPa only) left 1.0 % median, 2.2 % at the
# worst taxel with a sheet left out, and up to 5.5 % on sheets between them over 8 mm thick; these 77
# leave 0.27 % / 0.70 % (docs/pipeline.md, "Pressure contrast": scripts/pattern_spacing.py).
CONTRAST_MODULI_KPA = MODULI_KPA
CONTRAST_THICKNESSES_MM = (2.1, 4.2, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0)
# A uniform load means a sheet no larger than the face: tissue beyond the jaw holds the squeezed
# sheet back from bulging and loads the rim taxels more (docs/simulator.md), which an
# equilibration would take for film gain. A lab uses a pressure bladder; the simulation a sheet
# cut to the face.
FACE_MM = (16.0, 8.0)
DURATION_S = 3.0
EQUILIBRATION_S = 6.0  # one close and a long hold: the films' decay gives their time constants
SEED = 101


def phantom(path: Path, name: str, modulus_kpa: float, thickness_mm: float,
            size_mm: tuple[float, float] = (60.0, 30.0)) -> None:
    path.write_text(
        f'name = "{name}"\n'
        f'description = "Uniform rubber sheet for calibration, {modulus_kpa:g} kPa, {thickness_mm:g} mm"\n'
        f"thickness_mm = {thickness_mm!r}\nsize_mm = [{size_mm[0]!r}, {size_mm[1]!r}]\n"
        f"modulus_kpa = {modulus_kpa!r}\n",
        encoding="utf-8")


def simulate(palpate: str, tissue: Path, out: Path, seed: int, duration_s: float = DURATION_S,
             position_mm: tuple[float, float] = (30.0, 15.0)) -> None:
    out.unlink(missing_ok=True)  # a rerun records afresh
    subprocess.run([palpate, "simulate", "--tissue", str(tissue), "--position-mm", *(f"{v:g}" for v in position_mm),
                    "--duration", str(duration_s), "--hold", "--seed", str(seed), "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", help="directory for the recordings (default: a temporary one)")
    ap.add_argument("--out", default=str(ROOT / "resources" / "calibration" / "default.toml"))
    ap.add_argument("--no-equilibrate", dest="equilibrate", action="store_false",
                    help="do not equilibrate from the uniform sheet (by default each film's gain and time "
                         "constant are measured and stored with the calibration, for this device)")
    args = ap.parse_args(argv)
    palpate = str(Path(sys.executable).with_name("palpate"))
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="palpate-cal-"))
    work.mkdir(parents=True, exist_ok=True)
    def sheets(thicknesses_mm, moduli_kpa, first_seed):
        """Record a uniform sheet of each thickness and modulus (seeds from ``first_seed``): (name, kPa, mm)."""
        made = []
        for n, (t, e) in enumerate((t, e) for t in thicknesses_mm for e in moduli_kpa):
            name = f"sheet-{e:g}kpa-{t:g}mm"
            phantom(work / f"{name}.toml", name, e, t)
            simulate(palpate, work / f"{name}.toml", work / f"{name}.mcap", first_seed + n)
            made.append((name, e, t))
        return made

    samples = sheets(THICKNESSES_MM, MODULI_KPA, SEED)
    seed = SEED + len(samples)
    eq_name = f"uniform-{EQUILIBRATION[0]:g}kpa-{EQUILIBRATION[1]:g}mm"
    phantom(work / f"{eq_name}.toml", eq_name, *EQUILIBRATION, size_mm=FACE_MM)
    simulate(palpate, work / f"{eq_name}.toml", work / f"{eq_name}.mcap", seed, EQUILIBRATION_S,
             position_mm=(FACE_MM[0] / 2, FACE_MM[1] / 2))
    contrast = [name for name, _e, _t in samples + sheets(CONTRAST_THICKNESSES_MM, CONTRAST_MODULI_KPA, seed + 1)]
    lines = [
        'format = "palpate-calibration-data-1"',
        "",
        "[source]",
        'title = "Simulated 16x8 device: uniform rubber sheets recorded by scripts/make_sim_calibration.py"',
        'citation = "palpate simulate (sim/contact.py: taxel cells and 3D layer), 3 s holds at 6 N with 1.5 N at 10 Hz"',
        "",
        "[sensor]",
        "area_ratio = 11.6",
        "compliant_modulus_kpa = 24.0",
        "tissue_thickness_mm = 3.0",
        "",
        "[fit]",
        "ratio_sd = 0.002",
        "flexibility_bounds = [0.0, 20.0]",
        "ratio_resolution = 0.003",
        "",
    ]
    if args.equilibrate:
        lines += ["[equilibration]", f'recording = "{eq_name}.mcap"',
                  f'provenance = "uniform {EQUILIBRATION[0]:g} kPa sheet, {EQUILIBRATION[1]:g} mm, cut to the '
                  f'face ({FACE_MM[0]:g} x {FACE_MM[1]:g} mm), {EQUILIBRATION_S:g} s hold"', ""]
    for name, e, t in samples:
        lines += ["", "[[sample]]", f'id = "{name}"', f"modulus_lo_kpa = {e * 0.99!r}",
                  f"modulus_hi_kpa = {e * 1.01!r}", f"thickness_mm = {t!r}", f'recording = "{name}.mcap"',
                  f'provenance = "simulated sheet of {e:g} kPa +- 1 %, {t:g} mm"']
    for name in contrast:
        lines += ["", "[[contrast_sheet]]", f'recording = "{name}.mcap"',
                  f'provenance = "uniform sheet under the whole jaw ({name})"']
    data = work / "sim-16x8-data.toml"
    data.write_text("\n".join(lines) + "\n", encoding="utf-8")
    subprocess.run([palpate, "calibrate", str(data), "--out", args.out], check=True)
    shutil.copy(data, ROOT / "resources" / "calibration" / "sim-16x8-data.toml")
    print(f"recordings in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
