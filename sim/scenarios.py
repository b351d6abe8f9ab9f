"""Training scenarios and their scoring, without any GUI.

A scenario (``resources/scenarios/*.toml``) picks a phantom whose inclusions the
trainee cannot see::

    name = "liver-tumour"
    description = "Find the tumour in the liver lobe."
    tissue = "liver-with-tumour"    # shipped phantom name, or a file (relative to this one)
    targets = [0]                   # optional: which inclusions count (default all)
    tolerance_mm = 3.0              # optional: a mark this close to a target's edge still hits
    grasp_force_n = 6.0             # optional: the simulated jaw's squeeze
    time_limit_s = 300.0            # optional: shown to the trainee; not enforced here

A ``TrainingSession`` records grasps at positions and marks where the trainee
suspects an inclusion; ``reveal()`` scores it. Marks and targets are paired one
to one (an optimal assignment), a pair counting only when the mark lies inside
the target or within ``tolerance_mm`` of its edge; among pairings with the most
hits, the one with the smallest total localisation error wins. Localisation
error is the distance from the mark to the target's centre (to a vessel's axis).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from devices.errors import InvalidValueError
from devices.toml_schema import FileSchema, IntegerList, Number, Text
from devices.tomlfile import read_toml
from resources import resource_path
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import Inclusion, Phantom, load_phantom

DEFAULT_TOLERANCE_MM = 3.0
_NO_MATCH = 1e12


@dataclass(frozen=True)
class Scenario:
    """A training task: a phantom, which of its inclusions are targets, how close counts."""

    name: str
    phantom: Phantom
    targets: tuple[int, ...]
    tolerance_mm: float = DEFAULT_TOLERANCE_MM
    grasp_force_n: float = 6.0
    time_limit_s: float | None = None
    description: str = ""
    source: str = field(default="", compare=False)

    @property
    def target_inclusions(self) -> tuple[Inclusion, ...]:
        return tuple(self.phantom.inclusions[i] for i in self.targets)


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in resource_path("scenarios").glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name or a scenario file, validated (one line naming the key)."""
    text = str(name_or_path)
    path = Path(text).expanduser()
    if not path.is_file():
        shipped = resource_path("scenarios", f"{text}.toml")
        if text.endswith(".toml") or "/" in text or not shipped.is_file():
            raise InvalidValueError(
                f"scenario {text!r}: not a file and not a shipped scenario "
                f"(shipped: {', '.join(shipped_scenarios())})")
        path = shipped
    return parse_scenario(read_toml(path, SCENARIO_FILE.kind), source=str(path))


SCENARIO_FILE = FileSchema("scenario file", {
    "name": Text(),
    "description": Text(default=""),
    "tissue": Text(),
    "targets": IntegerList(default=None),
    "tolerance_mm": Number(0.0, lo_open=True, unit="mm", default=DEFAULT_TOLERANCE_MM),
    "grasp_force_n": Number(0.0, lo_open=True, unit="N", default=6.0),
    "time_limit_s": Number(0.0, lo_open=True, unit="s", default=None),
}, closed=True, name="a scenario")


def parse_scenario(data: dict, source: str = "<scenario>") -> Scenario:
    doc = SCENARIO_FILE.check(data, source)
    tissue = doc["tissue"]
    relative = Path(source).parent / tissue
    phantom = load_phantom(relative if (tissue.endswith(".toml") and relative.is_file()) else tissue)
    n = len(phantom.inclusions)
    targets = doc["targets"] if doc["targets"] is not None else tuple(range(n))
    if any(i >= n for i in targets):
        doc.out_of_range("targets", f"must list distinct inclusion indices of {phantom.name} (0..{n - 1})",
                         list(targets))
    return Scenario(
        name=doc["name"], phantom=phantom, targets=targets, tolerance_mm=doc["tolerance_mm"],
        grasp_force_n=doc["grasp_force_n"], time_limit_s=doc["time_limit_s"],
        description=doc["description"], source=source,
    )


# --- sessions and scores ------------------------------------------------------------------


@dataclass(frozen=True)
class Grasp:
    x_mm: float
    y_mm: float
    time_s: float


@dataclass(frozen=True)
class Mark:
    x_mm: float
    y_mm: float
    time_s: float


@dataclass(frozen=True)
class TargetResult:
    """One target after reveal: found by which mark (index into marks) and how far off."""

    index: int  # inclusion index in the phantom
    shape: str
    center_mm: tuple[float, float]
    modulus_kpa: float
    found: bool
    mark: int | None
    error_mm: float


@dataclass(frozen=True)
class Score:
    """The trainee's result: hits, misses, false marks, localisation error, time taken."""

    scenario: str
    hits: int
    misses: int
    false_marks: int
    localisation_error_mm: float  # mean over hits; NaN without hits
    max_localisation_error_mm: float
    time_taken_s: float
    grasps: int
    targets: tuple[TargetResult, ...]
    false_mark_indices: tuple[int, ...]

    @property
    def sensitivity(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 1.0

    def as_dict(self) -> dict:
        def clean(v):
            return None if isinstance(v, float) and math.isnan(v) else v

        return {
            "scenario": self.scenario, "hits": self.hits, "misses": self.misses,
            "false_marks": self.false_marks,
            "localisation_error_mm": clean(self.localisation_error_mm),
            "max_localisation_error_mm": clean(self.max_localisation_error_mm),
            "time_taken_s": self.time_taken_s, "grasps": self.grasps,
            "targets": [{"index": t.index, "shape": t.shape, "center_mm": list(t.center_mm),
                         "modulus_kpa": t.modulus_kpa, "found": t.found, "mark": t.mark,
                         "error_mm": clean(t.error_mm)} for t in self.targets],
            "false_mark_indices": list(self.false_mark_indices),
        }


def score_marks(scenario: Scenario, marks: list[tuple[float, float]], *, time_taken_s: float = 0.0,
                grasps: int = 0) -> Score:
    """Score marks against the scenario's targets (see the module doc for the pairing)."""
    targets = scenario.target_inclusions
    xy = np.asarray(marks, dtype=float).reshape(-1, 2)
    n_t, n_m = len(targets), xy.shape[0]
    errors = np.full((n_t, n_m), np.nan)
    eligible = np.zeros((n_t, n_m), dtype=bool)
    for i, inc in enumerate(targets):
        if n_m:
            errors[i] = inc.centre_distance_mm(xy[:, 0], xy[:, 1])
            eligible[i] = inc.edge_distance_mm(xy[:, 0], xy[:, 1]) <= scenario.tolerance_mm
    pairs: dict[int, int] = {}
    if n_t and n_m:
        cost = np.where(eligible, errors, _NO_MATCH)
        rows, cols = linear_sum_assignment(cost)
        pairs = {int(r): int(c) for r, c in zip(rows, cols, strict=True) if eligible[r, c]}
    results = []
    for i, inc in enumerate(targets):
        m = pairs.get(i)
        results.append(TargetResult(
            index=scenario.targets[i], shape=inc.shape.name, center_mm=inc.center_mm,
            modulus_kpa=inc.modulus_kpa, found=m is not None, mark=m,
            error_mm=float(errors[i, m]) if m is not None else math.nan))
    hit_errors = [r.error_mm for r in results if r.found]
    used = set(pairs.values())
    false_marks = tuple(j for j in range(n_m) if j not in used)
    return Score(
        scenario=scenario.name, hits=len(pairs), misses=n_t - len(pairs), false_marks=len(false_marks),
        localisation_error_mm=float(np.mean(hit_errors)) if hit_errors else math.nan,
        max_localisation_error_mm=float(np.max(hit_errors)) if hit_errors else math.nan,
        time_taken_s=float(time_taken_s), grasps=int(grasps), targets=tuple(results),
        false_mark_indices=false_marks,
    )


class TrainingSession:
    """One trainee's attempt at a scenario. ``clock`` (seconds) is injectable for tests.

    The clock starts at construction (or ``start()``) and stops at ``reveal()``.
    After reveal no more grasps or marks are taken; ``reveal()`` again returns
    the same score.
    """

    def __init__(self, scenario: Scenario, clock: Callable[[], float] = time.monotonic) -> None:
        self.scenario = scenario
        self._clock = clock
        self._start_s = clock()
        self._grasps: list[Grasp] = []
        self._marks: list[Mark] = []
        self._score: Score | None = None

    def start(self) -> None:
        """Restart the clock (and forget grasps and marks)."""
        self._check_open()
        self._start_s = self._clock()
        self._grasps.clear()
        self._marks.clear()

    @property
    def elapsed_s(self) -> float:
        return self._clock() - self._start_s

    @property
    def revealed(self) -> bool:
        return self._score is not None

    @property
    def grasps(self) -> tuple[Grasp, ...]:
        return tuple(self._grasps)

    @property
    def marks(self) -> tuple[Mark, ...]:
        return tuple(self._marks)

    def grasp(self, x_mm: float, y_mm: float) -> Grasp:
        """Record a grasp with the jaw centred at (x, y)."""
        self._check_open()
        g = Grasp(*_finite_xy(x_mm, y_mm), self.elapsed_s)
        self._grasps.append(g)
        return g

    def mark(self, x_mm: float, y_mm: float) -> int:
        """Mark a suspected inclusion at (x, y); returns the mark's index."""
        self._check_open()
        self._marks.append(Mark(*_finite_xy(x_mm, y_mm), self.elapsed_s))
        return len(self._marks) - 1

    def unmark(self, index: int) -> None:
        """Take back a mark (later marks move down by one)."""
        self._check_open()
        if not 0 <= index < len(self._marks):
            raise InvalidValueError(f"mark index {index} does not exist (there are {len(self._marks)})")
        del self._marks[index]

    def simulator(self, info=None, *, seed: int = 0, device_file=None, **settings):
        """A ``TissueSimulator`` of the device file's device (None: the shipped one) for this scenario's
        phantom at its grasp force (vibrating by a quarter of it)."""
        force = self.scenario.grasp_force_n
        profile = settings.pop("profile", None) or GraspProfile(target_force_n=force, vibration_n=0.25 * force)
        return TissueSimulator.for_device(self.scenario.phantom, device_file, info, seed=seed, profile=profile,
                                          **settings)

    def reveal(self) -> Score:
        """Stop the clock and score the marks."""
        if self._score is None:
            self._score = score_marks(
                self.scenario, [(m.x_mm, m.y_mm) for m in self._marks],
                time_taken_s=self.elapsed_s, grasps=len(self._grasps))
        return self._score

    def _check_open(self) -> None:
        if self._score is not None:
            raise InvalidValueError("this training session has been revealed; start a new one")


def _finite_xy(x_mm, y_mm) -> tuple[float, float]:
    x, y = float(x_mm), float(y_mm)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidValueError(f"position must be finite, got ({x_mm!r}, {y_mm!r})")
    return x, y
