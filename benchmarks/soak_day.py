"""A trial day in compressed time: hours of a session through its faults, in minutes.

``bench_soak --hours H`` runs the session the window, ``record`` and ``stream`` run
(``app.session.Session``: the pipeline, a recording restarted every 20 simulated minutes, LSL
outlets with raw frames, markers, the overforce threshold changed every 10 minutes) on a
simulated sensor that is read as fast as the session takes it. Time is the sensor's: frame k is at
k / rate. The sensor goes through a trial's faults on that clock (``TrialDaySource``): unplugged
for 5 s every 30 min (its clock and seq start again, a reconnect), stalled for 1 s every 17 min,
and a frame lost on the link every 2.3 s. Each fault is held until the session has seen the
state it puts the sensor in, as a session polling a live sensor would.

What it checks: every frame the sensor made is in a log, or counted (lost to a fault, read
between two recordings); every log is intact; alerts are still raised in the last hour; and the
process's resident memory, sampled every simulated 10 minutes, with tracemalloc's top growth
after warm-up to say what each remaining megabyte is.
"""

from __future__ import annotations

import threading
import time
import tracemalloc

import numpy as np

from devices.threaded_source import ThreadedSource
from devices.types import FrameBlock, SourceState

UNPLUG_EVERY_S, UNPLUG_S = 1800.0, 5.0
STALL_EVERY_S, STALL_S = 1020.0, 1.0
LOST_FRAME_EVERY_S = 2.3
RECORD_EVERY_S = 1200.0
THRESHOLD_EVERY_S = 600.0
SAMPLE_EVERY_S = 600.0


class TrialDaySource(ThreadedSource):
    """A generator's frames through a trial's faults (module docstring), as fast as they are read.

    ``made`` counts the frames the sensor produced; ``lost`` those a fault took (never delivered:
    unplugged, stalled, or lost on the link), so ``made == delivered + lost`` exactly.
    """

    thread_name = "trial-day-source"

    def __init__(self, generator, hours: float, block_frames: int = 100) -> None:
        super().__init__(max_queued_frames=20 * block_frames, info=generator.info)
        self.generator = generator
        self.rate = generator.info.sample_rate_hz
        self.total = int(round(hours * 3600 * self.rate))
        self.block_frames = block_frames
        self.made = 0
        self.lost = 0
        self.t0 = time.monotonic()
        self._seen = threading.Event()

    @property
    def simulated_s(self) -> float:
        return self.made / self.rate

    def state_changes(self):  # the session drains the log, then reads the state: a fault may go on
        out = super().state_changes()
        self._seen.set()
        return out

    def _hold(self, state: SourceState, reason: str) -> None:
        """Enter ``state`` and wait until the session has seen it (drained the log, read the state)."""
        self._seen.clear()
        self._set_state(state, reason)
        while not self._stopping.is_set() and not self._seen.wait(0.05):
            pass
        self._seen.clear()
        while not self._stopping.is_set() and not self._seen.wait(0.05):  # a second poll: read
            pass

    def _run(self) -> None:
        self._set_state(SourceState.STREAMING, "streaming")
        rate, n = self.rate, self.block_frames
        connection_start = 0  # frame index where the device's clock and seq last started at 0
        next_unplug, next_stall = UNPLUG_EVERY_S * rate, STALL_EVERY_S * rate
        next_lost = LOST_FRAME_EVERY_S * rate
        while self.made < self.total and not self._stopping.is_set():
            if self.made >= next_unplug:
                self._outage(int(UNPLUG_S * rate), SourceState.DISCONNECTED, "unplugged (simulated)")
                connection_start = self.made
                self._new_epoch()
                with self._lock:
                    self._stats.reconnects += 1
                self._hold(SourceState.CONNECTING, "reconnected (simulated)")
                self._set_state(SourceState.STREAMING, "streaming")
                next_unplug += UNPLUG_EVERY_S * rate
                continue
            if self.made >= next_stall:
                self._outage(int(STALL_S * rate), SourceState.STALLED, "no valid packet (simulated stall)")
                self._set_state(SourceState.STREAMING, "streaming")
                next_stall += STALL_EVERY_S * rate
                continue
            while next_lost < self.made:  # the link's losses that fell in an outage
                next_lost += LOST_FRAME_EVERY_S * rate
            counts = np.asarray(self.generator.generate(n))
            gaps = self.generator.last_jaw_gaps_mm()
            k = self.made + np.arange(n)
            keep = np.ones(n, bool)
            if k[-1] >= next_lost:  # one frame lost on the link: a seq gap the decoder counts
                keep[int(next_lost - k[0])] = False
                next_lost += LOST_FRAME_EVERY_S * rate
                with self._lock:
                    self._stats.dropped += 1
            since = k - connection_start
            host = self.t0 + k / rate
            block = FrameBlock(self.info, counts[keep], (since[keep] % 2**32).astype(np.uint32),
                               np.round(since[keep] * 1e6 / rate).astype(np.uint64), host[keep],
                               None if gaps is None else gaps[keep])
            self.made += n
            self.lost += int(np.count_nonzero(~keep))
            if not self._push(block, wait=True):
                return
        self._set_state(SourceState.STOPPED, "the day is over")

    def _outage(self, frames: int, state: SourceState, reason: str) -> None:
        """The sensor goes on sampling, nothing reaches the host: ``frames`` made and lost."""
        self._hold(state, reason)
        self.generator.generate(frames)
        self.made += frames
        self.lost += frames


def run_day(hours: float, tmp, trace: bool = True, lsl: bool = True, record: bool = True,
            trim: bool = False) -> dict:
    """The compressed trial day; what ``bench_soak`` prints. ``trim``: each memory sample also gives the
    heap's resident size after ``malloc_trim(0)`` (what the C allocator holds free but has not returned)."""
    from app.backend import Backend
    from app.lsl_publish import LslPublisher
    from app.session import Session
    from benchmarks.bench_gui import rss_mb
    from devices.log import open_recording
    from sim.forward import TissueSimulator
    from sim.phantoms import load_phantom

    backend = Backend(record_dir=tmp)
    files = backend.files
    from sim import defaults
    info, films = defaults.simulated_device(files.device_config)
    sim = TissueSimulator(load_phantom("liver-with-tumour"), info, films=films, seed=11,
                          position_mm=(22.0, 12.0))  # the tumour at the jaw's edge: stiff-spot edges
    source = TrialDaySource(sim, hours)
    session = Session(source, files.pipeline, label="soak-day", files=files)
    session.settings = {"overforce_threshold_n": 12.0}
    publisher = LslPublisher(raw=True, source_label=f"soak-{tmp.name}", frames_name=f"soak-frames-{tmp.name}")
    if lsl:
        session.start_publishing(publisher)
    logs, samples, recording_frames_read = [], [], []
    next_record, next_threshold, next_sample = 0.0, THRESHOLD_EVERY_S, 0.0
    thresholds = (12.0, 5.0)  # 5 N is below the simulated 6 N grasp: overforce raised, then cleared
    threshold_k = 0
    raised_by_hour: dict[int, int] = {}
    snap0 = None
    warm_index = 0  # the first sample of the slope: after warm-up and tracemalloc's start
    max_queued = 0
    wall0 = time.monotonic()
    session.start()
    try:
        while True:
            session.poll(0.01)
            if session.recorder is not None:
                queued = session.recorder.rec._queue.qsize()  # noqa: SLF001
                max_queued = max(max_queued, queued)
                if queued > 20:  # the writer keeps up with real time, not with 20x it: let it
                    time.sleep(0.005)
            t = source.simulated_s
            if record and t >= next_record:
                if session.recorder is not None:
                    logs.append(session.stop_recording().path)
                session.start_recording(backend.make_recorder(session))
                recording_frames_read.append(session.frames_read)
                next_record += RECORD_EVERY_S
                session.add_marker(f"recording {len(logs) + 1} at {t / 60:.0f} simulated min")
            if t >= next_threshold:
                threshold_k += 1
                value = thresholds[threshold_k % 2]
                session.pipeline.set_overforce_threshold(value)
                session.note_setting("overforce_threshold_n", value, f"overforce threshold set to {value:g} N")
                next_threshold += THRESHOLD_EVERY_S
            hour = int(t // 3600)
            raised_by_hour[hour] = session.alerts_raised - sum(v for h, v in raised_by_hour.items() if h != hour)
            if t >= next_sample:
                samples.append((t / 3600.0, rss_mb(), time.monotonic() - wall0, _rss_parts(trim)))
                if trace and snap0 is None and t >= 0.25 * hours * 3600:
                    tracemalloc.start(1)
                    snap0 = tracemalloc.take_snapshot()
                    # tracing costs memory of its own, once: the slope starts after it
                    samples.append((t / 3600.0, rss_mb(), time.monotonic() - wall0, _rss_parts(trim)))
                    warm_index = len(samples) - 1
                next_sample += SAMPLE_EVERY_S
            if source.error is not None:
                raise RuntimeError(f"the simulated sensor failed: {source.error!r}") from source.error
            if session.state is SourceState.STOPPED and source._queue_empty:  # noqa: SLF001
                break
    finally:
        # the last sample before tracemalloc's snapshots, which take memory of their own
        samples.append((source.simulated_s / 3600.0, rss_mb(), time.monotonic() - wall0, _rss_parts(trim)))
        growth = []
        if snap0 is not None:
            snap1 = tracemalloc.take_snapshot()
            growth = [(str(s.traceback[0]), s.size_diff / 2**20) for s in
                      snap1.compare_to(snap0, "lineno")[:8]]
            tracemalloc.stop()
        session.stop("the day is over")
        if session.last_recording is not None:
            logs.append(session.last_recording.path)
    in_logs, intact = 0, True
    for path in logs:
        with open_recording(path) as rec:
            check = rec.integrity()
            intact &= check.intact and rec.complete
            in_logs += check.frames
            not_recorded = sum(e.data.get("frames_not_recorded", 0) for e in rec.events
                               if e.kind == "recording")
            in_logs += not_recorded
    return {"hours": source.simulated_s / 3600.0, "wall_s": time.monotonic() - wall0,
            "made": source.made, "lost": source.lost, "read": session.frames_read,
            "before_first_recording": recording_frames_read[0] if recording_frames_read else 0,
            "accounted": in_logs, "logs": len(logs), "intact": intact, "samples": samples,
            "growth": growth, "raised_by_hour": raised_by_hour, "stats": source.stats,
            "published": publisher.samples["palpate-frames"], "max_queued": max_queued,
            "warm_index": warm_index}


def _rss_parts(trim: bool = False) -> dict[str, float]:
    """Anonymous and file-backed resident memory (MB): what grows, the heap or mapped files. With ``trim``,
    also ``Trimmed``: the anonymous part after glibc's ``malloc_trim(0)`` has returned the free pages it
    held, and ``Traced``: what Python's allocations hold (tracemalloc, when it traces)."""
    def read() -> dict[str, float]:
        out = {}
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(("RssAnon:", "RssFile:")):
                    out[line.split(":")[0]] = int(line.split()[1]) / 1024.0
        return out

    out = read()
    if trim:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
        out["Trimmed"] = read()["RssAnon"]
        out["Traced"] = tracemalloc.get_traced_memory()[0] / 2**20 if tracemalloc.is_tracing() else float("nan")
    return out


def slope_mb_per_hour(samples) -> float:
    """Least-squares slope of RSS (MB) against simulated hours of ``samples`` (after warm-up)."""
    t = np.array([s[0] for s in samples])
    m = np.array([s[1] for s in samples])
    if len(t) < 2 or np.ptp(t) == 0:
        return float("nan")
    return float(np.polyfit(t, m, 1)[0])
