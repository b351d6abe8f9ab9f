"""Faults of the sensor itself, per taxel and film (``--fault`` of ``palpate emulate`` and ``simulate``).

A link fault (``devices.faults``) corrupts bytes; a sensor fault corrupts what a
film measures, in well-formed frames: nothing is rejected, and only the signals
can tell. ``FaultedGenerator`` wraps any ``FrameGenerator`` and applies them to its
counts, vectorised over each block of frames, seeded, at the generator's own
clock (frame index / rate). The syntax extends the link faults' one:

    KIND[=VALUE]:ROW,COL[,FILM][@EVERY_S][+AT_S][~RAMP_S]

``ROW,COL`` count from 0 (the taxel ``rROWcCOL`` of every report); ``FILM`` is a
film name (``rigid``, ``total``; ``force`` on a force-only sensor) or its channel
number, all films when left out; ``+AT_S`` the onset in seconds of the stream
(default 0); ``~RAMP_S`` a slow onset, the fault growing linearly to its full
size over that many seconds (gain, noisy, crosstalk). Kinds:

- ``dead`` (``=zero``, the default, or ``=rail``): the film reads 0, or the ADC's rail (32767);
- ``stuck`` [=COUNTS]: the film holds a constant: COUNTS, or the count it read at the onset;
- ``noisy`` [=RMS]: Gaussian noise of RMS counts added (default 6; the simulator's films have 1);
- ``gain`` [=FACTOR]: the film's sensitivity multiplied by FACTOR (default 0.7);
- ``drift`` [=COUNTS_PER_S]: a slow offset, growing by that many counts a second (default 2);
- ``intermittent`` [=FRACTION]: the film drops out to 0 for FRACTION of the time (default 0.3),
  one dropout of random phase every EVERY_S seconds (``@``, default 1);
- ``crosstalk`` [=COUPLING]: the film also reads COUPLING (default 0.3) times the same film of
  the next taxel across the jaw (the previous one at the last column).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.types import FILM_NAMES, DeviceInfo, FrameGenerator

SENSOR_FAULT_KINDS = ("dead", "stuck", "noisy", "gain", "drift", "intermittent", "crosstalk")
RAIL_COUNT = 32767
_DEFAULTS = {"dead": 0.0, "stuck": math.nan, "noisy": 6.0, "gain": 0.7, "drift": 2.0, "intermittent": 0.3,
             "crosstalk": 0.3}
_RANGES = {"dead": (0.0, RAIL_COUNT), "stuck": (-RAIL_COUNT, RAIL_COUNT), "noisy": (0.0, 10000.0),
           "gain": (0.0, 100.0), "drift": (-10000.0, 10000.0), "intermittent": (0.0, 1.0), "crosstalk": (-10.0, 10.0)}
_RAMPED = ("noisy", "gain", "crosstalk")
SENSOR_FAULT_EVENT = "sensor_fault"  # a simulated log's record of an injected fault (its truth)
SYNTAX = "KIND[=VALUE]:ROW,COL[,FILM][@EVERY_S][+AT_S][~RAMP_S]"


@dataclass(frozen=True)
class SensorFault:
    """One fault of one taxel's film(s): ``kind`` with its ``value`` from ``at_s``, reaching it over ``ramp_s``.

    ``film`` is a channel index, a film name (resolved by ``check``), or None for every film of the taxel; ``every_s``
    is an intermittent fault's period.
    """

    kind: str
    row: int
    col: int
    film: int | str | None = None
    value: float | None = None
    at_s: float = 0.0
    ramp_s: float = 0.0
    every_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_FAULT_KINDS:
            raise InvalidValueError(f"sensor fault kind {self.kind!r} is not one of {', '.join(SENSOR_FAULT_KINDS)}")
        value = _DEFAULTS[self.kind] if self.value is None else float(self.value)
        lo, hi = _RANGES[self.kind]
        if not (math.isnan(value) and self.kind == "stuck") and not (math.isfinite(value) and lo <= value <= hi):
            raise InvalidValueError(f"fault {self.kind}: value must be in {lo:g}..{hi:g}, got {value!r}")
        object.__setattr__(self, "value", value)
        for name in ("at_s", "ramp_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidValueError(f"fault {self.kind}: {name} must be >= 0 s, got {v!r}")
        if self.ramp_s > 0 and self.kind not in _RAMPED:
            raise InvalidValueError(f"fault {self.kind}: a slow onset (~RAMP_S) is for {', '.join(_RAMPED)} only "
                                    "(drift is slow by itself)")
        if self.every_s is not None:
            if self.kind != "intermittent":
                raise InvalidValueError(f"fault {self.kind}: a period (@EVERY_S) is for intermittent only")
            if not (math.isfinite(self.every_s) and self.every_s > 0):
                raise InvalidValueError(f"fault intermittent: period must be positive seconds, got {self.every_s!r}")
        if self.row < 0 or self.col < 0 or (isinstance(self.film, int) and self.film < 0):
            raise InvalidValueError(f"fault {self.kind}: taxel r{self.row}c{self.col} does not exist")

    @property
    def period_s(self) -> float:
        return self.every_s if self.every_s is not None else 1.0

    @classmethod
    def parse(cls, text: str) -> SensorFault:
        """``KIND[=VALUE]:ROW,COL[,FILM][@EVERY_S][+AT_S][~RAMP_S]``, e.g. ``gain=1.4:3,5,rigid+20~30``."""
        spec = text.strip()
        film: int | str | None = None
        try:
            spec, ramp = spec.split("~", 1) if "~" in spec else (spec, "0")
            spec, at = spec.split("+", 1) if "+" in spec else (spec, "0")
            spec, every = spec.split("@", 1) if "@" in spec else (spec, None)
            head, where = spec.split(":", 1)
            parts = [p.strip() for p in where.split(",")]
            if len(parts) not in (2, 3):
                raise ValueError
            row, col = int(parts[0]), int(parts[1])
            if len(parts) == 3:
                film = int(parts[2]) if parts[2].isdigit() else parts[2]
            kind, _, v = head.partition("=")
            kind = kind.strip()
            value = None
            if v:
                value = {"zero": 0.0, "rail": float(RAIL_COUNT)}.get(v.strip()) if kind == "dead" else float(v)
                if value is None:
                    raise ValueError
            at_s, ramp_s = float(at), float(ramp)
            every_s = None if every is None else float(every)
        except ValueError:
            raise InvalidValueError(f"--fault {text!r}: a sensor fault is {SYNTAX} with numbers, "
                                    "e.g. gain=1.4:3,5,rigid+20~30 or dead=rail:0,0") from None
        return cls(kind, row, col, film, value, at_s, ramp_s, every_s)

    def check(self, info: DeviceInfo) -> SensorFault:
        """This fault on ``info``'s array (the taxel and film exist, a film name resolved), or a one-line error."""
        if self.row >= info.rows or self.col >= info.cols:
            raise InvalidValueError(f"--fault {self.kind}: taxel r{self.row}c{self.col} is outside the "
                                    f"{info.rows}x{info.cols} array (rows 0..{info.rows - 1}, cols 0..{info.cols - 1})")
        if self.kind == "crosstalk" and info.cols < 2:
            raise InvalidValueError("--fault crosstalk: a one-column array has no neighbour across the jaw")
        names = FILM_NAMES[info.films]
        film = self.film
        if isinstance(film, str):
            if film not in names:
                raise InvalidValueError(f"--fault {self.kind}: film {film!r} is not one of {', '.join(names)}")
            film = names.index(film)
        if film is not None and film >= info.films:
            raise InvalidValueError(f"--fault {self.kind}: film {film} does not exist ({info.films} per taxel)")
        return SensorFault(self.kind, self.row, self.col, film, self.value, self.at_s, self.ramp_s, self.every_s)

    def films(self, info: DeviceInfo) -> tuple[int, ...]:
        return tuple(range(info.films)) if self.film is None else (self.film,)

    def truth(self, info: DeviceInfo) -> dict:
        """What was injected, JSON-ready: the record of a simulated log's ``sensor_fault`` event."""
        names = FILM_NAMES[info.films]
        return {"fault": self.kind, "taxel": [self.row, self.col], "name": f"r{self.row}c{self.col}",
                "films": [names[f] for f in self.films(info)],
                "value": None if math.isnan(self.value) else self.value, "at_s": self.at_s,
                "ramp_s": self.ramp_s, "every_s": self.every_s if self.kind == "intermittent" else None}

    def describe(self, info: DeviceInfo) -> str:
        t = self.truth(info)
        onset = f" from {self.at_s:g} s" + (f" over {self.ramp_s:g} s" if self.ramp_s else "")
        value = "" if t["value"] is None else f" {t['value']:g}"
        return f"{self.kind}{value} on r{self.row}c{self.col} {'+'.join(t['films'])}{onset}"


class FaultedGenerator:
    """A ``FrameGenerator`` whose frames carry sensor faults: what the wrapped one makes, corrupted as they say."""

    def __init__(self, generator: FrameGenerator, faults, seed: int = 0) -> None:
        self.generator = generator
        info = generator.info
        self.faults = tuple(f.check(info) for f in faults)
        self._rng = np.random.default_rng([seed, 25])
        self._frame = 0  # frames generated so far: the faults' clock
        self._stuck: dict[int, np.ndarray] = {}  # fault index -> the counts it holds (films,)
        self._dropouts: dict[int, tuple[int, float]] = {}  # intermittent: (period index, dropout start s)

    @property
    def info(self) -> DeviceInfo:
        return self.generator.info

    def last_jaw_gaps_mm(self):
        return self.generator.last_jaw_gaps_mm()

    def generate(self, n: int) -> np.ndarray:
        clean = np.asarray(self.generator.generate(n))
        rate = self.info.sample_rate_hz
        t_s = (self._frame + np.arange(n)) / rate
        self._frame += n
        if not self.faults or n == 0:
            return clean
        out = clean.astype(np.float64)
        for i, f in enumerate(self.faults):
            on = t_s >= f.at_s
            if not on.any():
                continue
            films = list(f.films(self.info))
            cur = out[:, f.row, f.col, films]
            size = np.clip((t_s - f.at_s) / f.ramp_s, 0.0, 1.0) if f.ramp_s > 0 else on.astype(float)
            size = np.where(on, size, 0.0)[:, None]
            if f.kind == "dead":
                new = np.full_like(cur, f.value)
            elif f.kind == "stuck":
                if i not in self._stuck:
                    first = int(np.argmax(on))
                    self._stuck[i] = (cur[first].copy() if math.isnan(f.value) else np.full(len(films), f.value))
                new = np.broadcast_to(self._stuck[i], cur.shape)
            elif f.kind == "noisy":
                new = cur + size * f.value * self._rng.standard_normal(cur.shape)
            elif f.kind == "gain":
                new = cur * (1.0 + (f.value - 1.0) * size)
            elif f.kind == "drift":
                new = cur + (f.value * np.maximum(t_s - f.at_s, 0.0))[:, None]
            elif f.kind == "intermittent":
                new = np.where(self._dropped(i, f, t_s)[:, None], 0.0, cur)
            else:  # crosstalk: the neighbour across the jaw, as it reads without faults
                other = f.col + 1 if f.col + 1 < self.info.cols else f.col - 1
                new = cur + size * f.value * clean[:, f.row, other, films]
            out[:, f.row, f.col, films] = np.where(on[:, None], new, cur)
        return np.clip(np.rint(out), -RAIL_COUNT - 1, RAIL_COUNT).astype(clean.dtype)

    def _dropped(self, i: int, f: SensorFault, t_s: np.ndarray) -> np.ndarray:
        """Whether each frame falls in a dropout: one per period of ``f.period_s``, at a seeded random phase."""
        period = f.period_s
        k = np.floor((t_s - f.at_s) / period).astype(np.int64)
        starts = {}
        for p in np.unique(k[k >= 0]).tolist():  # one draw per period, never per frame
            last = self._dropouts.get(i)
            if last is not None and last[0] == p:
                starts[p] = last[1]
            else:
                starts[p] = float(self._rng.uniform(0.0, 1.0 - f.value)) * period
                self._dropouts[i] = (p, starts[p])
        if not starts:
            return np.zeros(t_s.shape, bool)
        first = min(starts)
        start_s = np.array([starts[p] for p in range(first, first + len(starts))])  # consecutive periods
        start = np.where(k >= 0, start_s[np.clip(k - first, 0, len(start_s) - 1)], np.inf)
        phase = (t_s - f.at_s) - k * period
        return (k >= 0) & (phase >= start) & (phase < start + f.value * period)
