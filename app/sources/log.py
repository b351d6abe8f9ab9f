"""``log:FILE``: a recorded log replayed (review mode), with the files it embeds."""

from __future__ import annotations

import math
from pathlib import Path

from app.backend import Opened, TissueContext
from sim.phantoms import load_phantom
from sim.pipeline_files import PipelineFiles
from sim.replay import ReplaySource


def open(backend, target: str) -> Opened:  # noqa: A001 - the registry's name for it
    from app.sources import KINDS
    path = Path(target)
    if not path.is_file():
        raise FileNotFoundError(2, "no such log file", str(path))
    src = ReplaySource(path)
    files = PipelineFiles.of_log(src.recording)  # a log reads with the files it embeds
    return Opened(KINDS["log"], src, path.name, replay=ReplayControl(src, _simulated_tissue(src)),
                  make_pipeline=lambda _info: files.pipeline(), files=files)


def event_time_s(event) -> float:
    """When an event's moment was: its ``t_s`` if it carries one (an alert, a scheduled marker), else when written."""
    t = event.data.get("t_s")
    return float(t) if isinstance(t, int | float) else float(event.time_s)


class ReplayControl:
    """Review-mode controls over a ReplaySource, with the log's markers and alerts."""

    def __init__(self, src, tissue: TissueContext | None = None) -> None:
        self.src = src
        self.tissue = tissue  # where a simulated log grasped, None for a recording of a device
        events = list(src.events)
        self.markers = [(event_time_s(e), str(e.text)) for e in events if e.kind == "marker"]
        self.alerts = [(event_time_s(e), str(e.text)) for e in events
                       if e.kind == "alert" and e.data.get("state") == "raised"]

    @property
    def duration_s(self) -> float:
        return float(self.src.duration_s)

    @property
    def position_s(self) -> float:
        return float(self.src.position_s)

    @property
    def playing(self) -> bool:
        return not bool(self.src.paused)

    @property
    def speed(self) -> float:
        return float(self.src.speed)

    def play(self) -> None:
        self.src.resume()

    def pause(self) -> None:
        self.src.pause()

    def set_speed(self, speed: float) -> None:
        self.src.set_speed(speed)

    def step(self, frames: int) -> None:
        """Forward ``frames`` frames, or back by seeking (replay only steps forward)."""
        if frames >= 1:
            self.src.step(int(frames))
        elif frames < 0:
            rate = self.src.info.sample_rate_hz
            self.src.seek(max(self.position_s + frames / rate - 1.0 / rate, 0.0))
            self.src.step(1)

    def seek(self, t_s: float) -> None:
        self.src.seek(t_s)

    def set_loop(self, on: bool) -> None:
        """Loop the whole log, or play it once."""
        if on:
            self.src.set_loop(0.0, self.duration_s)
        else:
            self.src.clear_loop()

    @property
    def looping(self) -> bool:
        return self.src.loop is not None


def _simulated_tissue(src) -> TissueContext | None:
    """The tissue and grasp position a ``palpate simulate`` log recorded, if it is one."""

    sim = next((e for e in src.events if e.kind == "simulation"), None)
    if sim is None:
        return None
    name, (x, y) = str(sim.data.get("tissue", "")), sim.data.get("position_mm", (math.nan, math.nan))
    try:
        phantom = load_phantom(name)
    except ValueError:  # a tissue file that is not here: the position alone is still worth showing
        size = (max(2 * float(x), 1.0), max(2 * float(y), 1.0))
    else:
        size = tuple(phantom.size_mm)
    info = src.info
    return TissueContext(name, f"Recorded simulation of {name} at ({float(x):g}, {float(y):g}) mm "
                         "(a log: the grasper stays where it was recorded).",
                         size, (info.rows * info.pitch_mm, info.cols * info.pitch_mm), (float(x), float(y)))


