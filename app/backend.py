"""What the window asks of the rest of Palpate: open a source, make a pipeline, list ports, scenarios.

The only place in app/ that knows the devices, feedback and sim APIs; the window
talks to these small adapters, so a test can hand it a fake backend with known
inputs and the real one is exercised end to end. It is imported only where the window is (``gui``, ``screenshot``).
"""

from __future__ import annotations

import html
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from serial.tools import list_ports as serial_ports

from app.choices import SourceKind, parse_source_spec
from devices.serial_source import SerialSource
from devices.types import DeviceInfo, FrameSource
from feedback.classes import load_classes
from feedback.cues import Synthesizer, to_int16
from feedback.pipeline import Pipeline
from feedback.types import Tone
from sim.forward import TissueSimulator
from sim.phantoms import load_phantom
from sim.pipeline_files import PipelineFiles
from sim.replay import ReplaySource
from sim.scenarios import Score as SessionScore
from sim.scenarios import TrainingSession, load_scenario, shipped_scenarios
from sim.source import SimulatedSource


class TrainingControl(Protocol):
    """A tissue the trainee steers the simulated grasper over (``FreeTraining``, ``ScenarioTraining``)."""

    name: str
    scenario: str | None  # the scenario's name; None: a tissue explored freely
    description: str
    size_mm: tuple[float, float]
    footprint_mm: tuple[float, float]
    position_mm: tuple[float, float]
    marks: list[tuple[float, float]]

    def set_position(self, x_mm: float, y_mm: float) -> None: ...

    def mark(self, x_mm: float, y_mm: float) -> None: ...

    def clear_marks(self) -> None: ...

    def reveal(self) -> Score: ...


@dataclass
class Opened:
    """A source ready to start and what the window needs to drive it."""

    kind: SourceKind
    source: FrameSource
    label: str
    replay: ReplayControl | None = None
    training: TrainingControl | None = None
    port: str | None = None  # the serial port's path
    make_pipeline: Callable[[DeviceInfo], Pipeline] | None = None  # None: the backend's (a log: its own files)
    files: PipelineFiles | None = None  # what make_pipeline reads with (and a recording embeds)


@dataclass(frozen=True)
class TissueContext:
    """The tissue a source grasps, as the training panel draws it (mm, tissue coordinates)."""

    name: str
    description: str
    size_mm: tuple[float, float]
    footprint_mm: tuple[float, float]
    position_mm: tuple[float, float]


@dataclass
class Score:
    """What reveal shows: an HTML summary and the true inclusions (x_mm, y_mm, radius_mm)."""

    html: str
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    raw: SessionScore | None = None  # the simulator's score of a scenario


class Backend:
    """The real Palpate: simulator, serial source, replay, pipeline, recorder."""

    igtl_port = 18944  # where the window serves OpenIGTLink (app.igtl_server.DEFAULT_PORT; 0: any free)

    def __init__(self, record_dir: Path | None = None, seed: int | None = None, *,
                 device_file: Path | None = None, calibration: Path | None = None) -> None:
        from app.library.link import LibraryLink
        self.record_dir = record_dir
        self.seed = seed
        self.device_file = device_file  # None: the shipped device file and calibration
        self.calibration = calibration
        self.library = LibraryLink()  # logs to open, recordings to index, trainees' scores
        self._files: PipelineFiles | None = None

    @property
    def files(self) -> PipelineFiles:
        """The device file and calibration live sources read with (read once, as bytes)."""
        if self._files is None:
            self._files = PipelineFiles.load(self.device_file, self.calibration)
        return self._files

    # classes and pipeline
    def classes(self) -> tuple[list[str], list[str]]:
        """Class names soft -> hard and their kPa ranges for the legend."""
        cls = load_classes()
        names = list(cls.names)
        bounds = [float(b) for b in cls.thresholds_kpa]
        ranges = []
        for i in range(len(names)):
            if i == 0:
                ranges.append(f"< {bounds[0]:g} kPa" if bounds else "")
            elif i == len(names) - 1:
                ranges.append(f"> {bounds[-1]:g} kPa")
            else:
                ranges.append(f"{bounds[i - 1]:g}-{bounds[i]:g} kPa")
        return names, ranges

    def make_pipeline(self, info):
        """The pipeline for a device: the device file must describe the same array."""
        return self.files.pipeline(info)

    def make_publisher(self, session, **options):
        """LSL outlets for a session (``app.lsl_publish``), made when publishing is switched on."""
        from app.lsl_publish import LslPublisher
        files = session.files or self.files
        return LslPublisher(calibration_name=files.calibration_name, source_label=session.label, **options)

    def make_igtl_server(self, label: str):
        """An OpenIGTLink server on loopback, OpenIGTLink's port (``app.igtl_server``), made when
        serving is switched on."""
        from app.igtl_server import LOOPBACK, IgtlServer
        return IgtlServer(LOOPBACK, self.igtl_port, source_label=label)

    def make_synth(self):
        """A function (cues, tone, n_samples) -> int16 PCM at 48 kHz (feedback's synthesiser)."""
        synth = Synthesizer(48_000)
        silent = Tone()

        def render(cues, tone, n):
            return to_int16(synth.render(int(n), tone or silent, tuple(cues)))
        return render

    # sources
    def list_ports(self) -> list[tuple[str, str]]:
        return [(p.device, p.description or "") for p in sorted(serial_ports.comports(), key=lambda p: p.device)]

    def scenarios(self) -> list[tuple[str, str]]:
        out = []
        for name in shipped_scenarios():
            out.append((name, load_scenario(name).description))
        return out

    def open(self, spec: str) -> Opened:
        kind, target = parse_source_spec(spec)
        if kind is SourceKind.SERIAL:
            if self.device_file is None:
                return Opened(kind, SerialSource(target), f"serial {target}", port=target, files=self.files)
            # the board the device file describes: its [wire] decodes (protocol v1 by default)
            device = self.files.device_config
            return Opened(kind, SerialSource.for_wire(target, device.wire, device.info), f"serial {target}",
                          port=target, files=self.files)
        if kind is SourceKind.LSL:
            from devices.lsl_source import LslSource
            if self.device_file is None:
                return Opened(kind, LslSource(target), f"LSL {target}", files=self.files)
            # another program's stream without desc/palpate: the device file describes it
            device = self.files.device_config
            return Opened(kind, LslSource(target, described=device.info, layout=device.wire.layout),
                          f"LSL {target}", files=self.files)
        if kind is SourceKind.LOG:
            path = Path(target)
            if not path.is_file():
                raise FileNotFoundError(2, "no such log file", str(path))
            src = ReplaySource(path)
            files = PipelineFiles.of_log(src.recording)  # a log reads with the files it embeds
            return Opened(kind, src, path.name, replay=ReplayControl(src, _simulated_tissue(src)),
                          make_pipeline=lambda _info: files.pipeline(), files=files)
        if target in shipped_scenarios():
            return self.open_scenario(target)
        phantom = load_phantom(target)
        sim = TissueSimulator.for_device(phantom, self.device_file, seed=self._seed())
        src = SimulatedSource(sim, realtime=True)
        return Opened(SourceKind.SIM, src, f"simulated {phantom.name}",
                      training=FreeTraining(src, sim, phantom.name), files=self.files)

    def open_scenario(self, name: str) -> Opened:
        session = TrainingSession(load_scenario(name))
        sim = session.simulator(seed=self._seed(), device_file=self.device_file)
        src = SimulatedSource(sim, realtime=True)
        return Opened(SourceKind.SIM, src, f"training: {name}",
                      training=ScenarioTraining(session, src, sim, name), files=self.files)

    def _seed(self) -> int:
        return self.seed if self.seed is not None else random.randrange(2**31)

    def make_recorder(self, session, **options):
        """A started recording of the session (``app.recording``), with the device file and
        calibration its pipeline reads with embedded; the closed log goes into the library."""
        from app.recording import start_recording
        options.setdefault("index", self.library.index_recording)
        return start_recording(session, session.files or self.files, record_dir=self.record_dir, **options)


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
