"""Test-only stand-ins: a scripted frame source and a pipeline that maps counts to a known map.

They let the window's tests drive exact, known inputs (class per taxel, flags,
forces) without depending on the simulator's physics. The end-to-end tests use
the real sources and pipeline instead.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from devices.types import DeviceInfo, FrameBlock, SourceState, SourceStats
from feedback.types import Alert, AlertState, Cue, Flag, TactileMap

INFO = DeviceInfo(rows=16, cols=8, sample_rate_hz=1000.0, volts_per_count=(1e-4, 1e-4), pitch_mm=2.5,
                  device_id="fake")


def pattern_counts(info: DeviceInfo = INFO) -> np.ndarray:
    """A known frame: channel 0 encodes the class (0..2) or a flag, channel 1 the force."""
    r, c = np.meshgrid(np.arange(info.rows), np.arange(info.cols), indexing="ij")
    code = np.where(r < 5, 0, np.where(r < 10, 1, 2))  # soft near the tip, hard near the hinge
    code = np.where((r == 14) & (c == 1), 10 + Flag.NO_READING, code)
    code = np.where((r == 14) & (c == 3), 10 + Flag.SOFTER_THAN_MEASURABLE, code)
    code = np.where((r == 14) & (c == 5), 10 + Flag.STIFFER_THAN_MEASURABLE, code)
    frame = np.stack([code, np.full_like(code, 100)], axis=-1).astype(np.int16)
    return frame


class FakeSource:
    """A FrameSource that emits a fixed frame at a rate, with scriptable state."""

    def __init__(self, info: DeviceInfo = INFO, rate_hz: float = 200.0, frame: np.ndarray | None = None):
        self._info = info
        self.rate_hz = rate_hz
        self.frame = pattern_counts(info) if frame is None else frame
        self._state = SourceState.CONNECTING
        self._stats = SourceStats()
        self._t_last = 0.0
        self._seq = 0
        self._lock = threading.Lock()
        self.started = False
        self.stopped = False
        self.error = None  # what ended it (FrameSource); a fake never fails

    @property
    def info(self):
        return self._info

    @property
    def state(self):
        return self._state

    @property
    def stats(self):
        return self._stats.snapshot()

    def start(self):
        self.started = True
        self._state = SourceState.STREAMING
        self._t_last = time.monotonic()

    def unplug(self):
        self._state = SourceState.DISCONNECTED

    def state_changes(self):
        return []

    def status_messages(self):
        return []

    def read(self, timeout=0.0):
        if self._state is not SourceState.STREAMING:
            return None
        now = time.monotonic()
        n = int((now - self._t_last) * self.rate_hz)
        if n <= 0:
            return None
        n = min(n, 1000)
        self._t_last = now
        seq = np.arange(self._seq, self._seq + n, dtype=np.uint32)
        self._seq += n
        self._stats.frames += n
        counts = np.broadcast_to(self.frame, (n, *self.frame.shape)).copy()
        return FrameBlock(self._info, counts, seq, seq.astype(np.uint64) * 1000,
                          np.full(n, now))

    def stop(self):
        self.stopped = True
        self._state = SourceState.STOPPED


class FakePipeline:
    """Maps the pattern frame to a TactileMap: class or flag from channel 0, force from channel 1."""

    N_CLASSES = 3
    device_mismatch = None
    equilibration_note = None
    tares = (0, 0)
    equilibrated = False

    def __init__(self, info: DeviceInfo):
        self.info = info
        self.overforce_n = 20.0  # the window sets its own threshold on every new pipeline
        self._state = SourceState.STREAMING
        self._t = 0.0
        self._lost_sent = False
        self._raised: dict[str, Alert] = {}

    def set_overforce_threshold(self, on_n):
        self.overforce_n = on_n

    def set_source_state(self, state, t_s=None, reason=""):
        self._state = state
        if not state.is_live:
            return self._map(None, cues=(Cue("sensor_lost", self._t),))
        return None


    def process(self, block: FrameBlock):
        self._t = float(block.device_time_us[-1]) * 1e-6
        return [self._map(block.counts[-1])]

    def _map(self, frame, cues=()):
        info = self.info
        shape = (info.rows, info.cols)
        live = frame is not None and self._state.is_live
        if frame is None:
            frame = np.zeros((*shape, 2), np.int16)
        code = frame[..., 0].astype(int)
        flag = np.where(code >= 10, code - 10, Flag.OK).astype(np.int8)
        cls = np.where(flag == Flag.OK, code, -1).astype(np.int8)
        modulus = np.where(flag == Flag.OK, 10.0 ** (1 + code), np.nan)
        force = frame[..., 1] * 0.001
        ratio = np.where(flag == Flag.OK, 0.1 + 0.3 * code, np.nan)
        grasp = float(force.sum())
        alerts = []
        if not live:
            alerts.append(Alert("sensor_lost", AlertState.RAISED, self._t, "sensor lost"))
        elif grasp > self.overforce_n:
            alerts.append(Alert("overforce", AlertState.RAISED, self._t,
                                f"grasp force {grasp:.1f} N, above the {self.overforce_n:g} N limit", value=grasp))
        now = {a.kind: a for a in alerts}
        edges = [a for k, a in now.items() if k not in self._raised]
        edges += [Alert(k, AlertState.CLEARED, self._t, f"{k} cleared") for k in self._raised if k not in now]
        self._raised = now
        return TactileMap(
            info=info, t_s=self._t, live=live, source_state=self._state,
            rigid_force_n=force * ratio, total_force_n=force, grasp_force_n=grasp,
            force_ratio=ratio, force_ratio_se=np.full(shape, 0.01),
            modulus_kpa=modulus, modulus_lo_kpa=modulus * 0.8, modulus_hi_kpa=modulus * 1.2,
            class_index=cls, flag=flag, contact=np.ones(shape, bool), quality_r2=np.full(shape, 0.95),
            amplitude_n=np.full(shape, 0.1), tooth_protrusion=np.where(flag == Flag.OK, 1 - ratio, 0.0),
            alerts=tuple(alerts), cues=tuple(cues), edges=tuple(edges),
        )


class FakeReplay(FakeSource):
    """A scripted log: 10 s long, markers at 2 and 6 s, an alert at 4 s; speed/pause/step/seek."""

    def __init__(self):
        super().__init__()
        self.duration_s = 10.0
        self.position_s = 0.0
        self.paused = True
        self.speed = 1.0
        from devices.log import LogEvent
        self.events = [LogEvent(2.0, "marker", "incision"), LogEvent(4.0, "alert", "overforce", {"alert": "overforce", "state": "raised"}),
                       LogEvent(5.0, "alert", "overforce cleared", {"alert": "overforce", "state": "cleared"}),
                       LogEvent(6.0, "marker", "tumour?")]
        self.steps = 0

    def read(self, timeout=0.0):
        if self._state is not SourceState.STREAMING:
            return None
        now = time.monotonic()
        dt = now - self._t_last
        self._t_last = now
        if self.paused:
            return None
        self.position_s = min(self.position_s + dt * self.speed, self.duration_s)
        self._t_last = now - 1.0 / self.rate_hz  # emit a frame per read
        return super().read(timeout)

    def resume(self):
        self.paused = False

    def pause(self):
        self.paused = True

    def set_speed(self, speed):
        self.speed = speed

    def step(self, frames):
        self.steps += frames
        self.position_s = min(max(self.position_s + frames / self._info.sample_rate_hz, 0.0), self.duration_s)

    def seek(self, t_s):
        self.position_s = t_s

    loop = None

    def set_loop(self, a, b):
        self.loop = (a, b)

    def clear_loop(self):
        self.loop = None


class FakeRecorder:
    def __init__(self, path):
        self.path = path
        self.library_warning = None
        self.frames = 0
        self.markers = []
        self.alerts = []
        self.states = []
        self.settings = []
        self.events = []
        self.stopped = False
        self.error = None

    def write(self, block):
        self.frames += len(block)

    def marker(self, text, **data):
        self.markers.append(text)

    def setting(self, key, value, text):
        self.settings.append((key, value))

    def event(self, kind, text, **data):
        self.events.append((kind, text))

    def continues(self, previous):
        self.previous = previous

    def alert(self, alert):
        self.alerts.append((alert.kind, alert.active))

    def source_log(self, changes, statuses):
        self.states.extend(c.state for c in changes)

    def stop(self, reason="stopped"):
        self.stopped = True


class FakeTraining:
    name = "fake-scenario"
    scenario = "fake-scenario"
    description = "a fake patch with one hidden disc at (20, 10) mm"

    def __init__(self, src):
        self.src = src
        self.size_mm = (60.0, 30.0)
        self.footprint_mm = (INFO.rows * INFO.pitch_mm, INFO.cols * INFO.pitch_mm)
        self.position_mm = (30.0, 15.0)
        self.marks = []
        self.revealed = False

    def set_position(self, x, y):
        self.position_mm = (min(max(x, 0.0), 60.0), min(max(y, 0.0), 30.0))

    def mark(self, x, y):
        self.marks.append((x, y))

    def clear_marks(self):
        self.marks.clear()

    def reveal(self):
        from app.backend import Score
        self.revealed = True
        hits = sum(1 for x, y in self.marks if (x - 20) ** 2 + (y - 10) ** 2 <= 9)
        return Score(f"hits {hits}, misses {1 - min(hits, 1)}, false marks {len(self.marks) - hits}",
                     [(20.0, 10.0, 3.0)])


class FakeBackend:
    """The window's backend with fake sources and the fake pipeline."""

    def __init__(self):
        from app.library.link import LibraryLink
        self.opened = []
        self.device_files = []  # the device_file each open was given
        self.recorders = []
        self.library = LibraryLink()  # the real library, in the test's own data directory

    def classes(self):
        return ["soft", "medium", "hard"], ["< 10 kPa", "10-100 kPa", "> 100 kPa"]

    def make_pipeline(self, info):
        return FakePipeline(info)

    def make_synth(self):
        def render(cues, tone, n):
            return np.zeros(n, np.int16)
        return render

    def list_ports(self):
        return [("/dev/ttyFAKE0", "fake port")]

    def offers(self):
        from app.sources import Offer
        return [Offer("serial:/dev/ttyFAKE0", "/dev/ttyFAKE0", "fake port"),
                Offer("lsl:fake-stream", "LSL fake-stream", "type PVDF, 256 channels")]

    def scenarios(self):
        return [("fake-scenario", "fake")]

    def open(self, spec, device_file=None, **options):
        from app.backend import Opened
        from app.sources import parse_source_spec
        from app.sources.log import ReplayControl
        kind, target = parse_source_spec(spec)
        if kind.name == "log":
            src = FakeReplay()
            op = Opened(kind, src, target, replay=ReplayControl(src))
        elif kind.name == "serial":
            op = Opened(kind, FakeSource(), f"serial {target}", port=target)
        else:
            src = FakeSource()
            op = Opened(kind, src, f"simulated {target}", training=FakeTraining(src))
        self.opened.append(op)
        self.device_files.append(device_file)
        return op

    def open_scenario(self, name):
        return self.open(f"sim:{name}")

    def make_recorder(self, session, **options):
        rec = FakeRecorder(f"/tmp/fake-{len(self.recorders)}.mcap")
        self.recorders.append(rec)
        return rec
