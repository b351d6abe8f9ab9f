"""A scripted training session: the real simulator, pipeline and scorer, without a window.

``palpate train`` plays a list of grasp positions and marks. Each palpation
moves the simulated jaw there and grasps once (one cycle of the scenario's
grasp profile: open, close, squeeze, hold vibrating, release), the frames go
through the feedback pipeline as in the window (one pipeline for the session;
a grasp reports only the windows that lie wholly inside it), and what the trainee would
have felt is reported: the grasp force, the stiffest reading and whether the
hard-inclusion alert sounded. The marks are then scored by
``sim.scenarios.TrainingSession``. The session's clock is simulated time (one
grasp cycle per palpation), so a script scores the same on any machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from devices.errors import InvalidValueError
from feedback.types import Flag

MAX_POINTS = 1000


def parse_points(text: str, flag: str) -> list[tuple[float, float]]:
    """``"X,Y;X,Y;..."`` (mm) -> [(x, y), ...]; an empty text is no points. Errors name ``flag``."""
    points = []
    for k, part in enumerate(p for p in str(text).split(";") if p.strip()):
        xy = part.split(",")
        try:
            x, y = (float(v) for v in xy) if len(xy) == 2 else (None, None)
        except ValueError:
            x = y = None
        if x is None or not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > 1e6:
            raise InvalidValueError(f"{flag}: point {k + 1} {part.strip()!r} is not X,Y in mm "
                                    "(finite numbers, e.g. \"20,12;25,10\")")
        points.append((x, y))
    if len(points) > MAX_POINTS:
        raise InvalidValueError(f"{flag}: {len(points)} points; at most {MAX_POINTS}")
    return points


@dataclass(frozen=True)
class Palpation:
    """What one scripted grasp gave the trainee."""

    x_mm: float
    y_mm: float
    contact_taxels: int  # taxels touching tissue at the peak of the grasp
    max_grasp_force_n: float
    stiffest_kpa: float | None  # the largest in-range median reading over the grasp
    stiffest_taxel: tuple[int, int] | None
    stiffer_than_measurable: bool  # some taxel read stiffer than the calibration measures
    stiff_spot_alert: bool  # the stiff-spot alert was active during the grasp

    def as_dict(self) -> dict[str, Any]:
        return {"position_mm": [self.x_mm, self.y_mm], "contact_taxels": self.contact_taxels,
                "max_grasp_force_n": self.max_grasp_force_n, "stiffest_kpa": self.stiffest_kpa,
                "stiffest_taxel": None if self.stiffest_taxel is None else list(self.stiffest_taxel),
                "stiffer_than_measurable": self.stiffer_than_measurable,
                "stiff_spot_alert": self.stiff_spot_alert}


def play_scripted_session(scenario_name: str, palpations: list[tuple[float, float]],
                          marks: list[tuple[float, float]], seed: int = 0):
    """Grasp at each palpation, mark, reveal; returns (Score, [Palpation, ...])."""
    from feedback.pipeline import Pipeline
    from sim import defaults
    from sim.scenarios import TrainingSession, load_scenario
    from sim.source import generated_block

    scenario = load_scenario(scenario_name)
    clock_s = [0.0]
    session = TrainingSession(scenario, clock=lambda: clock_s[0])
    info, films = defaults.device()
    simulator = session.simulator(info, seed=seed, films=films)
    pipeline = Pipeline(defaults.device_config())
    profile_s = simulator.profile.period_s
    frames_per_grasp = int(round(profile_s * info.sample_rate_hz))
    # a map's time is its newest frame's: the first map wholly in a grasp ends window - 1 frames in
    first_whole_s = (pipeline.window_frames - 1.5) / info.sample_rate_hz
    felt = []
    for x_mm, y_mm in palpations:
        session.grasp(x_mm, y_mm)
        simulator.set_position(x_mm, y_mm)
        simulator.restart_grasp()
        start_s = simulator.time_s
        first = int(round(start_s * info.sample_rate_hz))
        # as the window gets them: with the device's description (its own films, equilibrated) and jaw gap
        maps = pipeline.process(generated_block(simulator, simulator.generate(frames_per_grasp), first, start_s))
        # only windows wholly inside this grasp: none that still holds the previous position
        maps = [m for m in maps if m.t_s >= start_s + first_whole_s]
        clock_s[0] += profile_s
        felt.append(_what_was_felt(x_mm, y_mm, maps))
    for x_mm, y_mm in marks:
        session.mark(x_mm, y_mm)
    return session.reveal(), felt


def _what_was_felt(x_mm: float, y_mm: float, maps) -> Palpation:
    force = [m.grasp_force_n for m in maps if np.isfinite(m.grasp_force_n)]
    peak = int(np.argmax(force)) if force else None
    ok = [np.where(np.asarray(m.flag) == Flag.OK, m.modulus_kpa, np.nan) for m in maps]
    stiffest = taxel = None
    if ok:
        stack = np.stack(ok)
        have = ~np.all(np.isnan(stack), axis=0)
        if have.any():
            median = np.full(stack.shape[1:], -np.inf)
            median[have] = np.nanmedian(stack[:, have], axis=0)
            r, c = np.unravel_index(int(np.argmax(median)), median.shape)
            stiffest, taxel = float(median[r, c]), (int(r), int(c))
    return Palpation(
        x_mm=float(x_mm), y_mm=float(y_mm),
        contact_taxels=int(np.count_nonzero(maps[peak].contact)) if peak is not None else 0,
        max_grasp_force_n=float(max(force)) if force else 0.0,
        stiffest_kpa=stiffest, stiffest_taxel=taxel,
        stiffer_than_measurable=any(bool(np.any(np.asarray(m.flag) == Flag.STIFFER_THAN_MEASURABLE))
                                    for m in maps),
        stiff_spot_alert=any(a.kind == "stiff_spot" for m in maps for a in m.alerts))
