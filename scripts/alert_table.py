"""The table in docs/pipeline.md: every shipped phantom and scenario, the alerts each raises.

    python scripts/alert_table.py > /tmp/table.md

For each shipped phantom, the jaw (the shipped 16 x 8 device) is placed at the
phantom's middle and on every inclusion's centre, and grasps twice: the
simulator's repeating grasps (8 s, as ``palpate simulate`` does by default) and a
held grasp (6 s, ``--hold``). The frames run through the pipeline with the
shipped calibration, as ``palpate simulate`` then ``analyze`` do.

The truth is read off the phantom file, not the simulator: a stiff spot is due
where an inclusion at least twice as stiff as the tissue around it covers 3 mm^2
or more of the jaw's face; a vessel where a pulsing inclusion covers 2 mm^2 or
more; stiff tissue where 90 % of the face lies on hard (>= 80 kPa) tissue. A
raised alert that is not due is a false alarm, a due one not raised a miss.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedback.calibration import load_calibration  # noqa: E402
from feedback.pipeline import Pipeline  # noqa: E402
from sim import defaults  # noqa: E402
from sim.forward import TissueSimulator  # noqa: E402
from sim.grasp import GraspProfile  # noqa: E402
from sim.phantoms import load_phantom, shipped_phantoms  # noqa: E402
from sim.scenarios import load_scenario, shipped_scenarios  # noqa: E402
from sim.source import generated_block  # noqa: E402

KINDS = ("stiff_spot", "vessel", "stiff_tissue", "overforce")
HARD_KPA = 80.0


def footprint(info, x_mm, y_mm, step_mm=0.1):
    """Points covering the jaw's face (mm), ``step_mm`` apart."""
    half_x, half_y = info.rows * info.pitch_mm / 2, info.cols * info.pitch_mm / 2
    xs = np.arange(x_mm - half_x + step_mm / 2, x_mm + half_x, step_mm)
    ys = np.arange(y_mm - half_y + step_mm / 2, y_mm + half_y, step_mm)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return gx, gy, step_mm * step_mm


def surrounding_kpa(phantom, i: int) -> float:
    """The median modulus just outside inclusion ``i`` (a ring 1-2 mm beyond its extent)."""
    inc = phantom.inclusions[i]
    angles = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    cx, cy = inc.center_mm
    values = []
    for r in np.linspace(0.5, 30, 120):
        x, y = cx + r * np.cos(angles), cy + r * np.sin(angles)
        outside = ~inc.contains(x, y)
        if outside.mean() > 0.9:  # the first ring wholly outside it
            ring = [phantom.modulus_at(x + dr * np.cos(angles), y + dr * np.sin(angles)) for dr in (1.0, 2.0)]
            values = np.concatenate(ring)
            break
    values = np.asarray(values, dtype=float)
    return float(np.nanmedian(values)) if np.isfinite(values).any() else float("nan")


def due(phantom, info, x_mm, y_mm) -> dict[str, bool]:
    gx, gy, cell = footprint(info, x_mm, y_mm)
    index = phantom.paint(gx, gy)
    out = {k: False for k in KINDS}
    for i, inc in enumerate(phantom.inclusions):
        area = (index == i).sum() * cell
        if inc.pulsing and area >= 2.0:
            out["vessel"] = True
        if area >= 3.0 and inc.modulus_kpa >= 2.0 * surrounding_kpa(phantom, i):
            out["stiff_spot"] = True
    modulus = phantom.modulus_at(gx, gy)
    on = np.isfinite(modulus)
    out["stiff_tissue"] = bool(on.any() and (modulus[on] >= HARD_KPA).mean() >= 0.9)
    return out


def raised(phantom, position, profile, seconds, force_n=6.0) -> dict[str, list[float]]:
    sim = TissueSimulator(phantom, position_mm=position, profile=profile, seed=0)
    pipe = Pipeline(defaults.device_config(), load_calibration())
    got: dict[str, list[float]] = {}
    n0 = 0
    for _ in range(seconds):
        block = generated_block(sim, sim.generate(1000), n0, n0 * 1e-3)
        n0 += 1000
        for m in pipe.process(block):
            for e in m.edges:
                if e.active:
                    got.setdefault(e.kind, []).append(round(e.t_s, 2))
    return got


def roles() -> dict[tuple[str, int], str]:
    """(phantom, inclusion) -> which scenario has it as a target or a distractor."""
    out: dict[tuple[str, int], str] = {}
    for name in shipped_scenarios():
        sc = load_scenario(name)
        for i in range(len(sc.phantom.inclusions)):
            role = "target" if i in sc.targets else "distractor"
            out[(sc.phantom.name, i)] = f"{role} of `{name}`"
    return out


def main() -> None:
    info = defaults.device_config().info
    scen = roles()
    print("| phantom | jaw at (mm) | on | due | raised, repeating grasps (first at s) | raised, held grasp "
          "(first at s) | false alarms | misses |")
    print("|---|---|---|---|---|---|---:|---:|")
    totals = [0, 0, 0]
    for name in shipped_phantoms():
        ph = load_phantom(name)
        places = [((ph.size_mm[0] / 2, ph.size_mm[1] / 2), "middle")]
        for i, inc in enumerate(ph.inclusions):
            label = f"inclusion {i} ({inc.shape.name}, {inc.modulus_kpa:g} kPa)"
            if (name, i) in scen:
                label += f", {scen[(name, i)]}"
            places.append((tuple(inc.center_mm), label))
        for (x, y), label in places:
            want = due(ph, info, x, y)
            cells, fa, miss = [], 0, 0
            for profile, seconds in ((GraspProfile(), 8), (GraspProfile.hold_and_vibrate(), 6)):
                got = raised(ph, (x, y), profile, seconds)
                cells.append(", ".join(f"{k} x{len(v)} ({v[0]:g})" for k, v in got.items()) or "none")
                fa += sum(1 for k in got if not want.get(k, False))
                miss += sum(1 for k, w in want.items() if w and k not in got)
            totals[0] += 2
            totals[1] += fa
            totals[2] += miss
            due_text = ", ".join(k for k, w in want.items() if w) or "none"
            print(f"| `{name}` | ({x:g}, {y:g}) | {label} | {due_text} | {cells[0]} | {cells[1]} | {fa} | {miss} |",
                  flush=True)
    print(f"\n{totals[0]} grasps: {totals[1]} false alarms, {totals[2]} misses.")


if __name__ == "__main__":
    main()
