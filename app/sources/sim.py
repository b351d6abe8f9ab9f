"""``sim:NAME|FILE``: a simulated tissue explored freely, or a training scenario (training mode)."""

from __future__ import annotations

import html
import math

from app.backend import Opened, Score
from sim.forward import TissueSimulator
from sim.phantoms import load_phantom
from sim.scenarios import TrainingSession, load_scenario, shipped_scenarios
from sim.source import SimulatedSource


def open(backend, target: str, *, device_file=None) -> Opened:  # noqa: A001 - the registry's name
    """A shipped scenario by name, else a phantom (a shipped name or a TOML file)."""
    if target in shipped_scenarios():
        return open_scenario(backend, target, device_file=device_file)
    from app.sources import KINDS
    phantom = load_phantom(target)
    files = backend.files_for(device_file)
    sim = TissueSimulator.for_device(phantom, backend.device_file_for(device_file), seed=backend.new_seed())
    src = SimulatedSource(sim, realtime=True)
    return Opened(KINDS["sim"], src, f"simulated {phantom.name}",
                  training=FreeTraining(src, sim, phantom.name), files=files)


def open_scenario(backend, name: str, *, device_file=None) -> Opened:
    from app.sources import KINDS
    session = TrainingSession(load_scenario(name))
    files = backend.files_for(device_file)
    sim = session.simulator(seed=backend.new_seed(), device_file=backend.device_file_for(device_file))
    src = SimulatedSource(sim, realtime=True)
    return Opened(KINDS["sim"], src, f"training: {name}",
                  training=ScenarioTraining(session, src, sim, name), files=files)


class FreeTraining:
    """Moving the grasper over a named tissue with nothing hidden (``gui --source sim:TISSUE``)."""

    scenario: str | None = None  # the scenario's name; None: a tissue explored freely

    def __init__(self, src, sim, name: str) -> None:
        self.src = src
        self.sim = sim
        self.name = name
        self.marks: list[tuple[float, float]] = []
        self.phantom = sim.phantom
        self.size_mm = tuple(self.phantom.size_mm)
        info = sim.info
        self.footprint_mm = (info.rows * info.pitch_mm, info.cols * info.pitch_mm)
        self.position_mm = tuple(sim.position_mm)
        self.description = f"Free exploration of {name}, a known tissue: reveal shows its inclusions."

    def set_position(self, x_mm: float, y_mm: float) -> None:
        x = min(max(float(x_mm), 0.0), self.size_mm[0])
        y = min(max(float(y_mm), 0.0), self.size_mm[1])
        self.src.set_position(x, y)
        self.position_mm = (x, y)

    def mark(self, x_mm: float, y_mm: float) -> None:
        self.marks.append((float(x_mm), float(y_mm)))

    def clear_marks(self) -> None:
        self.marks.clear()

    def reveal(self) -> Score:
        truth = _inclusion_circles(self.phantom.inclusions)
        return Score(f"<b>{len(truth)}</b> inclusion(s) in {html.escape(self.phantom.name)}; "
                     f"{len(self.marks)} mark(s).", truth)


class ScenarioTraining(FreeTraining):
    """A scenario with hidden inclusions, scored by sim's TrainingSession."""

    def __init__(self, session, src, sim, name: str) -> None:
        super().__init__(src, sim, name)
        self.session = session
        self.scenario = name
        self.description = session.scenario.description
        self._last_grasp: tuple[float, float] | None = None

    def set_position(self, x_mm: float, y_mm: float) -> None:
        super().set_position(x_mm, y_mm)
        last = self._last_grasp
        if not self.session.revealed and (last is None or math.dist(last, self.position_mm) >= 1.0):
            self.session.grasp(*self.position_mm)
            self._last_grasp = self.position_mm

    def mark(self, x_mm: float, y_mm: float) -> None:
        self.session.mark(x_mm, y_mm)
        super().mark(x_mm, y_mm)

    def clear_marks(self) -> None:
        for i in reversed(range(len(self.session.marks))):
            self.session.unmark(i)
        super().clear_marks()

    def reveal(self) -> Score:
        sc = self.session.reveal()
        truth = _inclusion_circles(self.session.scenario.target_inclusions)
        err = sc.localisation_error_mm
        err_text = f"{err:.1f} mm" if math.isfinite(err) else "-"
        text = (f"<b>hits {sc.hits}</b>, misses {sc.misses}, false marks {sc.false_marks}<br>"
                f"localisation error {err_text}, time {sc.time_taken_s:.0f} s, {sc.grasps} grasps")
        return Score(text, truth, sc)


def _inclusion_circles(inclusions) -> list[tuple[float, float, float]]:
    out = []
    for inc in inclusions:
        out.append((float(inc.center_mm[0]), float(inc.center_mm[1]), float(inc.shape.extent_mm)))
    return out
