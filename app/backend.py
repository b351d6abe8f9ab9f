"""What the window asks of the rest of Palpate: open a source, make a pipeline, list ports, scenarios.

The only place in app/ that knows the devices, feedback and sim APIs; the window
talks to these small adapters, so a test can hand it a fake backend with known
inputs and the real one is exercised end to end. Imports are lazy.
"""

from __future__ import annotations

import html
import time
from dataclasses import dataclass, field
from pathlib import Path

from devices.errors import InvalidValueError

SOURCE_KINDS = ("sim", "serial", "log")
DEFAULT_TISSUE = "liver-with-tumour"
DEFAULT_OVERFORCE_N = 15.0


def parse_source_spec(spec: str) -> tuple[str, str]:
    """``sim:NAME``, ``serial:PATH`` or ``log:FILE`` -> (kind, target)."""
    kind, sep, target = str(spec).partition(":")
    if not sep or kind not in SOURCE_KINDS or not target:
        raise InvalidValueError(
            f"--source {spec!r}: expected sim:NAME, serial:PATH or log:FILE (e.g. sim:{DEFAULT_TISSUE})")
    return kind, target


@dataclass
class Opened:
    """A started-able source and what the window needs to drive it."""

    kind: str
    source: object
    label: str
    replay: object | None = None
    training: object | None = None


@dataclass
class Score:
    """What reveal shows: an HTML summary and the true inclusions (x_mm, y_mm, radius_mm)."""

    html: str
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    raw: object | None = None


class Backend:
    """The real Palpate: simulator, serial source, replay, pipeline, recorder."""

    overforce_threshold_n = DEFAULT_OVERFORCE_N

    def __init__(self, record_dir: Path | None = None) -> None:
        self.record_dir = record_dir

    # classes and pipeline
    def classes(self) -> tuple[list[str], list[str]]:
        from feedback.classes import load_classes
        cls = load_classes()
        names = list(cls.names)
        bounds = list(getattr(cls, "thresholds_kpa", getattr(cls, "boundaries_kpa", [])))
        ranges = []
        for i in range(len(names)):
            lo = bounds[i - 1] if i > 0 and i - 1 < len(bounds) else None
            hi = bounds[i] if i < len(bounds) else None
            if lo is None and hi is not None:
                ranges.append(f"< {hi:g} kPa")
            elif hi is None and lo is not None:
                ranges.append(f"> {lo:g} kPa")
            elif lo is not None:
                ranges.append(f"{lo:g}-{hi:g} kPa")
            else:
                ranges.append("")
        return names, ranges

    def make_pipeline(self, info):
        from feedback.pipeline import Pipeline
        return Pipeline(info)

    def make_synth(self):
        """A function (cues, tone, n_samples) -> int16 PCM at 48 kHz, or None without a synthesiser."""
        try:
            from feedback.cues import CueSynth
        except ImportError:
            return None
        synth = CueSynth(sample_rate_hz=48_000)

        def render(cues, tone, n):
            return synth.render(cues, tone, n)
        return render

    # sources
    def list_ports(self) -> list[tuple[str, str]]:
        from serial.tools import list_ports
        return [(p.device, p.description or "") for p in sorted(list_ports.comports(), key=lambda p: p.device)]

    def scenarios(self) -> list[tuple[str, str]]:
        try:
            from sim.scenarios import list_scenarios
        except ImportError:
            return []
        return [(s.name, s.description) for s in list_scenarios()]

    def open(self, spec: str) -> Opened:
        kind, target = parse_source_spec(spec)
        if kind == "serial":
            from devices.serial_source import SerialSource
            return Opened("serial", SerialSource(target), f"serial {target}")
        if kind == "log":
            path = Path(target)
            if not path.is_file():
                raise FileNotFoundError(2, "no such log file", str(path))
            from sim.replay import ReplaySource
            src = ReplaySource(path)
            return Opened("log", src, path.name, replay=ReplayControl(src))
        from sim.source import SimulatedSource
        src = SimulatedSource(target, realtime=True)
        return Opened("sim", src, f"simulated {target}", training=FreeTraining(src, target))

    def open_scenario(self, name: str) -> Opened:
        from sim.scenarios import TrainingSession
        session = TrainingSession(name)
        src = session.source
        return Opened("sim", src, f"training: {name}", training=ScenarioTraining(session, name))

    def make_recorder(self, session):
        from devices.recorder import Recorder
        rec = Recorder(session.info, directory=self.record_dir)
        rec.start()
        return rec


class ReplayControl:
    """Review-mode controls over a ReplaySource."""

    def __init__(self, src) -> None:
        self.src = src
        self.markers = [(float(t), str(text)) for t, text in getattr(src, "markers", [])]
        self.alerts = [(float(t), str(text)) for t, text in getattr(src, "alerts", [])]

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
        self.src.step(frames)

    def seek(self, t_s: float) -> None:
        self.src.seek(t_s)


class FreeTraining:
    """Moving the grasper over a named tissue with no hidden score (``gui --source sim:NAME``)."""

    description = "Free exploration: the tissue is known, nothing is scored."

    def __init__(self, src, name: str) -> None:
        self.src = src
        self.name = name
        self.marks: list[tuple[float, float]] = []
        phantom = src.phantom
        self.size_mm = tuple(phantom.size_mm)
        info = src.info
        self.footprint_mm = (info.rows * info.pitch_mm, info.cols * info.pitch_mm)
        self.position_mm = tuple(src.position_mm)
        self.started_s = time.monotonic()

    def set_position(self, x_mm: float, y_mm: float) -> None:
        x = min(max(x_mm, 0.0), self.size_mm[0])
        y = min(max(y_mm, 0.0), self.size_mm[1])
        self.src.set_position(x, y)
        self.position_mm = (x, y)

    def mark(self, x_mm: float, y_mm: float) -> None:
        self.marks.append((float(x_mm), float(y_mm)))

    def clear_marks(self) -> None:
        self.marks.clear()

    def reveal(self) -> Score:
        truth = _inclusion_circles(self.src.phantom)
        return Score(f"<b>{len(truth)}</b> inclusion(s) in this tissue; {len(self.marks)} mark(s).", truth)


class ScenarioTraining(FreeTraining):
    """A scenario with hidden inclusions, scored by sim's TrainingSession."""

    def __init__(self, session, name: str) -> None:
        self.session = session
        super().__init__(session.source, name)
        self.description = getattr(session, "description", "")

    def mark(self, x_mm: float, y_mm: float) -> None:
        self.session.mark(x_mm, y_mm)
        super().mark(x_mm, y_mm)

    def clear_marks(self) -> None:
        self.session.clear_marks()
        super().clear_marks()

    def reveal(self) -> Score:
        sc = self.session.reveal()
        truth = _inclusion_circles(self.src.phantom)
        err = getattr(sc, "localisation_error_mm", float("nan"))
        text = (f"<b>hits {sc.hits}</b>, misses {sc.misses}, false marks {sc.false_marks}<br>"
                f"localisation error {err:.1f} mm, time {getattr(sc, 'time_s', 0.0):.0f} s")
        return Score(html.escape("") + text, truth, sc)


def _inclusion_circles(phantom) -> list[tuple[float, float, float]]:
    out = []
    for inc in getattr(phantom, "inclusions", []):
        c = getattr(inc, "center_mm", None)
        if c is None:
            continue
        r = getattr(inc, "radius_mm", None)
        if r is None:
            axes = getattr(inc, "semi_axes_mm", None) or (getattr(inc, "width_mm", 2.0) / 2,)
            r = max(axes)
        out.append((float(c[0]), float(c[1]), float(r)))
    return out
