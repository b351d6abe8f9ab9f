"""What the window asks of the rest of Palpate: open a source, make a pipeline, list ports, scenarios.

The only place in app/ that knows the devices, feedback and sim APIs; the window
talks to these small adapters, so a test can hand it a fake backend with known
inputs and the real one is exercised end to end. It is imported only where the window is (``gui``, ``screenshot``).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from serial.tools import list_ports as serial_ports

from app.sources import Offer, SourceKind, parse_source_spec
from devices.types import DeviceInfo, FrameSource
from feedback.classes import load_classes
from feedback.cues import Synthesizer, to_int16
from feedback.pipeline import Pipeline
from feedback.types import Tone
from sim.pipeline_files import PipelineFiles
from sim.scenarios import Score as SessionScore
from sim.scenarios import load_scenario, shipped_scenarios

if TYPE_CHECKING:
    from app.sources.log import ReplayControl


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
    make_pipeline: Callable[[DeviceInfo], Pipeline] | None = None  # None: files' (or, without files, the backend's)
    files: PipelineFiles | None = None  # what make_pipeline reads with (and a recording embeds)

    def __post_init__(self) -> None:
        if self.make_pipeline is None and self.files is not None:
            self.make_pipeline = self.files.pipeline  # the device file this source was opened with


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

    def open(self, spec: str, *, device_file: Path | None = None, **options) -> Opened:
        """The source a spec names, opened by its kind (``app.sources``): ``device_file`` reads a live
        source with another device file than the backend's (the Monitor's per-source choice)."""
        kind, target = parse_source_spec(spec)
        return kind.open(self, target, device_file=device_file, **options)

    def open_scenario(self, name: str) -> Opened:
        from app.sources.sim import open_scenario
        return open_scenario(self, name)

    def offers(self) -> list[Offer]:
        """Every live source there is to open now, of every kind that offers some (the Monitor's list)."""
        from app.sources import SOURCE_KINDS
        return [offer for kind in SOURCE_KINDS if kind.mode == "monitor" for offer in kind.offers(self)]

    def device_file_for(self, device_file: Path | None) -> Path | None:
        """The device file a source reads with: the one given for it, else the backend's (None: shipped)."""
        return Path(device_file) if device_file is not None else self.device_file

    def files_for(self, device_file: Path | None) -> PipelineFiles:
        """What a live source reads with: the backend's files, or its calibration with another device file."""
        if device_file is None or self.device_file is not None and Path(device_file) == Path(self.device_file):
            return self.files
        return PipelineFiles.load(Path(device_file), self.calibration)

    def new_seed(self) -> int:
        """The simulator's seed: the backend's, or a fresh one for each tissue opened."""
        return self.seed if self.seed is not None else random.randrange(2**31)

    def make_recorder(self, session, **options):
        """A started recording of the session (``app.recording``), with the device file and
        calibration its pipeline reads with embedded; the closed log goes into the library."""
        from app.recording import start_recording
        options.setdefault("index", self.library.index_recording)
        return start_recording(session, session.files or self.files, record_dir=self.record_dir, **options)
