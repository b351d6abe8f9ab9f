"""Palpate's live maps, force and events (and raw frames) as Lab Streaming Layer outlets.

Qt-free. ``LslPublisher`` is handed what a ``Session`` routes: every block of
frames and every map the pipeline makes. Streams (docs/lsl.md):

- ``palpate-map`` (``TactileMap``): float32, one channel per taxel ``r{row}c{col}``,
  the modulus in kPa (NaN no reading, -inf softer / +inf stiffer than
  measurable), one sample per map; of a force-only sensor (its desc says
  ``measures`` "force only") each taxel's force in N instead;
- ``palpate-force`` (``Force``): quasi-static grasp force (N) and the selected
  taxel's force ratio, one sample per map;
- ``palpate-events`` (``Markers``): one JSON string per alert raised or cleared,
  per marker and per change of the selected taxel;
- ``palpate-frames`` (``PVDF``, with ``raw=True``): every frame the session read, in
  the chunks it read them, with the jaw gap (``devices.lsl_frames``), so a relay
  reads as the sensor does.

Samples are stamped with the LSL clock (``FrameClock``): a frame at its capture
as the device clock spaces them, anchored to the earliest arrivals, never later
than its arrival and never before the previous stamp; a map at its newest
frame's stamp. Frames relayed from an LSL stream keep their own stamps. Frames
carry ``time.monotonic()`` arrival times; the offset to the LSL clock is
measured again every ``CLOCK_REFRESH_S``. Outlets for the device's shape are
made at its first block and remade when the device changes. pylsl is imported
here only, lazily by the callers.
"""

from __future__ import annotations

import collections
import json
import math
import time

import numpy as np

from app.publishers import alert_event
from devices.lsl_frames import frames_stream_info, jaw_samples

MAP_STREAM = "palpate-map"
FORCE_STREAM = "palpate-force"
EVENTS_STREAM = "palpate-events"
FRAMES_STREAM = "palpate-frames"
MAP_TYPE = "TactileMap"
FORCE_TYPE = "Force"
EVENTS_TYPE = "Markers"
CLOCK_REFRESH_S = 5.0  # how often the offset between time.monotonic() and LSL's clock is measured again
NOT_PROTECTED = ("LSL has no authentication: anyone who can reach this machine's network "
                 "can find and read these streams")


def import_pylsl():
    """pylsl, or a one-line error saying how to get it."""
    try:
        import pylsl
    except ImportError as exc:  # pragma: no cover - pylsl is a dependency
        raise OSError(f"Lab Streaming Layer is not available (pip install pylsl): {exc}") from None
    return pylsl


class LslPublisher:
    """Outlets for one Palpate session; ``close()`` withdraws them."""

    def __init__(self, *, raw: bool = False, calibration_name: str = "",
                 source_label: str = "", linger_s: float = 0.0, frames_name: str = FRAMES_STREAM) -> None:
        self._lsl = import_pylsl()
        self.raw = bool(raw)
        self.calibration_name = calibration_name
        self.source_label = source_label
        self.frames_name = frames_name  # the raw frames' stream name (tests give each run its own)
        self.linger_s = float(linger_s)  # outlets stay up this long after the last sample, so inlets get it
        self.selected: tuple[int, int] | None = None  # set by select()
        self._clock_offset_s = 0.0
        self._offset_measured_s = -math.inf
        self._measure_offset()
        self._frame_clock = FrameClock()
        self._last_map_stamp = -math.inf
        self._info = None
        self._map = self._force = self._frames = None
        self._nan_map: np.ndarray | None = None
        events = self._lsl.StreamInfo(EVENTS_STREAM, EVENTS_TYPE, 1, self._lsl.IRREGULAR_RATE,
                                      self._lsl.cf_string, f"palpate-events:{source_label}")
        self._describe(events.desc(), {"encoding": "one JSON object per sample (docs/lsl.md)",
                                       "source": source_label})
        self._events = self._lsl.StreamOutlet(events)
        self.samples = {MAP_STREAM: 0, FORCE_STREAM: 0, EVENTS_STREAM: 0, FRAMES_STREAM: 0}

    @property
    def stream_names(self) -> list[str]:
        names = [MAP_STREAM, FORCE_STREAM, EVENTS_STREAM]
        return [*names, self.frames_name] if self.raw else names

    def _measure_offset(self) -> None:
        """LSL's clock against time.monotonic() (the same clock on Linux; measured to be sure): the
        tightest of three readings."""
        best = None
        for _ in range(3):
            t0 = time.monotonic()
            lsl_now = self._lsl.local_clock()
            t1 = time.monotonic()
            if best is None or t1 - t0 < best[0]:
                best = (t1 - t0, lsl_now - (t0 + t1) / 2)
        self._clock_offset_s = best[1]
        self._offset_measured_s = time.monotonic()

    def lsl_time(self, monotonic_s) -> np.ndarray:
        """``time.monotonic()`` times on the LSL clock."""
        if time.monotonic() - self._offset_measured_s >= CLOCK_REFRESH_S:
            self._measure_offset()
        return np.asarray(monotonic_s, dtype=np.float64) + self._clock_offset_s

    # outlets
    def _describe(self, element, fields: dict) -> None:
        palpate = element.append_child("palpate")
        for key, value in fields.items():
            palpate.append_child_value(key, str(value))

    def prepare(self, info, map_rate_hz: float) -> None:
        """Make the outlets of a device before its first frame (a log's device is known)."""
        self._ensure(info, map_rate_hz)

    def wait_for_inlet(self, timeout_s: float) -> bool:
        """Wait until an inlet subscribes to the map stream; False after ``timeout_s``."""
        return bool(self._map is not None and self._map.wait_for_consumers(float(timeout_s)))

    def _ensure(self, info, map_rate_hz: float) -> None:
        if info == self._info:
            return
        lsl = self._lsl
        self._map = self._force = self._frames = None  # withdraw the old device's outlets
        # stable across restarts of the same command, so inlets (LabRecorder) recover
        tag = f"{info.device_id or 'palpate'}:{info.rows}x{info.cols}:{self.source_label}"
        measures = "force only" if info.force_only else "force and stiffness"
        fields = {"rows": info.rows, "cols": info.cols, "films": info.films, "measures": measures,
                  "pitch_mm": repr(float(info.pitch_mm)),
                  "device_id": info.device_id, "calibration": self.calibration_name,
                  "source": self.source_label, "map_rate_hz": repr(float(map_rate_hz))}
        m = lsl.StreamInfo(MAP_STREAM, MAP_TYPE, info.rows * info.cols, map_rate_hz,
                           lsl.cf_float32, f"palpate-map:{tag}")
        if info.force_only:  # no modulus exists: the map is each taxel's force
            self._describe(m.desc(), {**fields, "units": "N", "no_data": "NaN"})
        else:
            self._describe(m.desc(), {**fields, "units": "kPa",
                                      "no_reading": "NaN", "softer_than_measurable": "-inf",
                                      "stiffer_than_measurable": "+inf"})
        unit, kind = ("N", "force") if info.force_only else ("kPa", "modulus")
        channels = m.desc().append_child("channels")
        for r in range(info.rows):
            for c in range(info.cols):
                ch = channels.append_child("channel")
                ch.append_child_value("label", f"r{r}c{c}")
                ch.append_child_value("unit", unit)
                ch.append_child_value("type", kind)
        f = lsl.StreamInfo(FORCE_STREAM, FORCE_TYPE, 2, map_rate_hz, lsl.cf_float32,
                           f"palpate-force:{tag}")
        if self.selected is not None and not (self.selected[0] < info.rows
                                              and self.selected[1] < info.cols):
            self.selected = None
        sel = "none" if self.selected is None else f"{self.selected[0]},{self.selected[1]}"
        self._describe(f.desc(), {**fields, "selected_taxel": sel,
                                  **({"force_ratio": "none (a force-only sensor): NaN"} if info.force_only else {})})
        channels = f.desc().append_child("channels")
        for label, unit in (("grasp_force_n", "N"), ("force_ratio", "ratio")):
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", unit)
        self._map = lsl.StreamOutlet(m)
        self._force = lsl.StreamOutlet(f)
        if self.raw:
            self._frames = lsl.StreamOutlet(frames_stream_info(lsl, info, self.frames_name,
                                                               f"{self.frames_name}:{tag}"))
        self._info = info
        self._nan_map = np.full(info.rows * info.cols, np.nan, dtype=np.float32)

    # what the session hands over
    def publish(self, block, maps, map_rate_hz: float) -> None:
        """The frames of ``block`` (with ``raw``) and the maps they completed."""
        stamps = None
        if block is not None and len(block):
            self._ensure(block.info, map_rate_hz)
            stamps = self.frame_times(block)  # once per block: the clock moves on with each call
            if self._frames is not None:
                n = len(block)
                sample = np.concatenate([block.counts.reshape(n, -1), jaw_samples(block.jaw_gap_mm, n)],
                                        axis=1)
                self._frames.push_chunk(np.ascontiguousarray(sample), stamps.tolist())
                self.samples[FRAMES_STREAM] += n
        if maps:
            # the outlets describe the device the frames declare; a map carries the device
            # file's description (another id or pitch), which must not remake them
            if self._info is None:
                self._ensure(maps[0].info, map_rate_hz)
            self._push_maps(maps, block, stamps)

    def _push_maps(self, maps, block, frame_stamps) -> None:
        arrival = self._arrivals(maps, block, frame_stamps)
        values = np.empty((len(maps), self._info.rows * self._info.cols), dtype=np.float32)
        force = np.full((len(maps), 2), np.nan, dtype=np.float32)
        sel = self.selected
        for i, m in enumerate(maps):
            if m.live:
                values[i] = (m.total_force_n if m.force_only else m.modulus_or_bound_kpa()).reshape(-1)
                force[i, 0] = m.grasp_force_n
                if sel is not None:
                    force[i, 1] = m.force_ratio[sel]
            else:
                values[i] = self._nan_map
        arrival = np.maximum.accumulate(np.maximum(arrival, self._last_map_stamp))  # never back
        self._last_map_stamp = float(arrival[-1])
        stamps = arrival.tolist()
        self._map.push_chunk(values, stamps)
        self._force.push_chunk(force, stamps)
        self.samples[MAP_STREAM] += len(maps)
        self.samples[FORCE_STREAM] += len(maps)
        for m, t in zip(maps, stamps, strict=True):
            for a in m.edges:
                self.event(alert_event(a), t)

    def frame_times(self, block) -> np.ndarray:
        """LSL time stamp of each frame of ``block`` (``FrameClock``; a relayed LSL stream's own)."""
        if block.lsl_time_s is not None:
            return self._frame_clock.keep_order(block.lsl_time_s)
        return self._frame_clock.stamps(block.device_time_us, self.lsl_time(block.host_time_s))

    def _arrivals(self, maps, block, frame_stamps) -> np.ndarray:
        """LSL time of each map's newest frame: found in ``block`` by its device time, else now."""
        out = np.full(len(maps), self._lsl.local_clock())
        if block is None or not len(block):
            return out
        device_s = block.device_time_us.astype(np.float64) * 1e-6
        host = frame_stamps
        for i, m in enumerate(maps):
            hit = np.flatnonzero(device_s == m.device_time_s) if m.live else ()
            if len(hit):
                out[i] = host[hit[-1]]
        return out

    def event(self, payload: dict, lsl_time_s: float | None = None) -> None:
        """One event as strict JSON (non-finite numbers are null) on the events stream."""
        text = json.dumps(payload, allow_nan=False, separators=(",", ":"))
        stamp = self._lsl.local_clock() if lsl_time_s is None else float(lsl_time_s)
        self._events.push_sample([text], stamp)
        self.samples[EVENTS_STREAM] += 1

    def marker(self, text: str, **data) -> None:
        self.event({"kind": "marker", "text": str(text), **data})

    def select(self, taxel: tuple[int, int] | None) -> None:
        """The taxel whose force ratio the force stream carries (None: NaN)."""
        taxel = None if taxel is None else (int(taxel[0]), int(taxel[1]))
        if taxel != self.selected:
            self.selected = taxel
            self.event({"kind": "selection", "taxel": None if taxel is None else list(taxel),
                        "text": "no taxel selected" if taxel is None
                        else f"taxel row {taxel[0]}, col {taxel[1]} selected"})

    def close(self) -> None:
        """Withdraw every outlet (inlets see the streams go), ``linger_s`` after the last sample."""
        if self.linger_s > 0 and self._events is not None and any(self.samples.values()):
            time.sleep(self.linger_s)
        self._map = self._force = self._frames = self._events = None
        self._info = None


class FrameClock:
    """LSL time stamps of frames that keep the device clock's spacing and never go back.

    A source hands frames over in blocks that share one arrival time (a serial read,
    a simulator's 10 ms block) and arrive late by a varying amount. A frame's stamp is
    its device time plus an offset: the smallest arrival-minus-device-time of the last
    ``window_s`` (a frame can arrive late, never early, so the least delayed sets it),
    which follows a device clock drifting against the host's within ``window_s`` times
    the drift (0.5 ms at 100 ppm). A stamp is never later than its frame's arrival and
    always after the previous one; a device clock that goes back (a restarted device,
    a replay sought back) starts the offset afresh. Stepping the stamp once per block
    instead made 13 of 12,469 steps of a simulated stream go back (worst -5.5 ms).
    """

    MIN_STEP_S = 1e-6

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = float(window_s)
        self._lags: collections.deque[tuple[float, float]] = collections.deque()  # (arrival, least lag)
        self._last_device_s = -math.inf
        self._last_stamp_s = -math.inf

    def stamps(self, device_time_us: np.ndarray, arrival_s: np.ndarray) -> np.ndarray:
        device_s = np.asarray(device_time_us, dtype=np.float64) * 1e-6
        arrival_s = np.asarray(arrival_s, dtype=np.float64)
        back = np.flatnonzero(np.diff(device_s) < 0) + 1  # a block across a device restart: in parts
        if len(back):
            cuts = [0, *back.tolist(), len(device_s)]
            return np.concatenate([self._segment(device_s[a:b], arrival_s[a:b])
                                   for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
        return self._segment(device_s, arrival_s)

    def _segment(self, device_s: np.ndarray, arrival_s: np.ndarray) -> np.ndarray:
        if not len(device_s):
            return arrival_s.copy()
        if device_s[0] < self._last_device_s:
            self._lags.clear()  # the device clock went back: a new timeline
        lag = arrival_s - device_s
        now = float(arrival_s[-1])
        self._lags.append((now, float(lag.min())))
        while self._lags and self._lags[0][0] < now - self.window_s:
            self._lags.popleft()
        offset = min(v for _t, v in self._lags)
        self._last_device_s = float(device_s[-1])
        return self.keep_order(np.minimum(device_s + offset, arrival_s))

    def keep_order(self, stamps_s: np.ndarray) -> np.ndarray:
        """``stamps_s``, each at least ``MIN_STEP_S`` after the one before (and after the last
        stamp given out)."""
        stamps = np.asarray(stamps_s, dtype=np.float64).copy()
        if not len(stamps):
            return stamps
        steps = np.arange(len(stamps)) * self.MIN_STEP_S
        floor = np.maximum.accumulate(np.maximum(stamps - steps, self._last_stamp_s + self.MIN_STEP_S))
        stamps = floor + steps
        self._last_stamp_s = float(stamps[-1])
        return stamps
