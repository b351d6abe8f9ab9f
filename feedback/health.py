"""Sensor health from the signals alone, while in use: dead, stuck, intermittent, noisy, gain-moved and drifting films.

Per hop, none per frame, from what the signal stage already summed
(``ClosedHops.d3_counts2``, ``mean_counts``) and from the hop's readings; the
arithmetic hop by hop in one compiled call a block (feedback/health_core.py):

- **flat**: a film whose counts change by no third difference over a whole hop
  (every real film shows its amplifier's noise, about a count, in every hop)
  while most of the array's same films are not flat and their median noise is
  at least ``min_noise_counts``. Flat for ``dead_after_s``
  in a row is ``DEAD`` (it reads 0 or the ADC's rail) or ``STUCK`` (any other
  constant); not flat for ``alive_after_s`` clears it. Flat stretches coming and
  going (about ``intermittent_on`` of them begun within ``intermittent_tau_s``,
  smoothed) is ``INTERMITTENT``.
- **noisy**: a film's noise (third differences: a hop's slow signal cancels,
  a 10 Hz vibration of 1000 counts adds a tenth of a count) against the median of the array's same
  films, smoothed over ``noise_tau_s``: ``noisy_ratio`` times the median's RMS
  or more is ``NOISY``.
- **gain moved**: on uniform tissue the force ratio is the same on every taxel
  whatever its load, and the total film follows the pressure. A taxel's log
  ratio is compared with the median of its 3 x 3 neighbours' fresh readings,
  only where those neighbours agree among themselves (their spread under
  ``coherence``: not at an inclusion's or a vessel's edge, where ratios differ
  for a reason), and its log total force with its neighbours' likewise. Averaged
  over ``gain_observations`` readings, a ratio that departs by more than the
  array's own scatter allows (``gain_floor``, or ``gain_scatter`` times the
  robust spread of every taxel's departure: a device without an equilibration
  scatters more) while its total force does not move with it (a stiff lump
  raises both, the rim raises the total alone: the total's departure is taken
  relative to the taxels of the same rim position) is ``GAIN``: its rigid film
  when the total stayed, its total film when the total moved the other way.
  A gain moved on both films alike keeps the ratio and is not seen here.

- **drifting**: a film whose offset drifts faster than the drift compensation
  follows (``feedback/health_drift.py``: its force with the jaw open stays beyond
  the compensation's dead band for ``drift_unfollowed_s`` of open-jaw hops);
  the signal stage says which (``ClosedHops.drift_unfollowed``), and it is the
  least of the faults: a taxel with another shows that one.

A flagged taxel is masked by the pipeline: ``Flag.SENSOR_FAULT``, no modulus, no
class, out of the grasp force and of every alert's counts (docs/pipeline.md).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from devices.types import FILM_NAMES
from feedback import health_core


class TaxelFault(enum.IntEnum):
    """What is wrong with a taxel's film (the worst of its films), 0 when nothing."""

    NONE = 0
    DEAD = health_core.DEAD
    STUCK = health_core.STUCK
    INTERMITTENT = health_core.INTERMITTENT
    NOISY = health_core.NOISY
    GAIN = health_core.GAIN
    DRIFT = 6  # an offset drifting faster than the drift compensation follows (feedback/health_drift.py)

    @property
    def text(self) -> str:
        return _FAULT_TEXT[self]


_FAULT_TEXT = {TaxelFault.NONE: "ok", TaxelFault.DEAD: "dead", TaxelFault.STUCK: "stuck",
               TaxelFault.INTERMITTENT: "intermittent", TaxelFault.NOISY: "noisy", TaxelFault.GAIN: "gain moved",
               TaxelFault.DRIFT: "drifting"}


@dataclass(frozen=True)
class HealthSettings:
    """Thresholds of the health checks (docs/pipeline.md, "Sensor health", has the measurements behind them)."""

    min_noise_counts: float = 0.5  # RMS of the array's films for the flat checks to apply
    dead_after_s: float = 1.0
    alive_after_s: float = 2.0
    intermittent_tau_s: float = 10.0
    intermittent_on: float = 1.8  # dropouts within intermittent_tau_s (smoothed: two recent ones)
    intermittent_off: float = 0.3
    noise_tau_s: float = 2.0
    noisy_ratio: float = 2.5
    noisy_clear_ratio: float = 1.6
    gain_observations: int = 10  # checked readings (every GAIN_EVERY-th hop's) averaged
    gain_min_observations: int = 15
    gain_floor: float = 0.18  # log(1.2): a ratio 20 % off its neighbours'
    gain_scatter: float = 6.0
    coherence: float = 0.05
    gain_check: bool = True  # off for a stimulus whose ratios differ with equal loads (no tissue does that)
    # drift compensation (feedback/health_drift.py): learnt on hops with at most drift_jaw_contacts taxels
    # in contact, where a taxel's neighbours carry under drift_unloaded_n, from its force beyond drift_band_n
    drift_compensation: bool = True
    drift_band_n: float = 0.008
    drift_unloaded_n: float = 0.005
    drift_gain: float = 0.04
    drift_damping: float = 0.5
    drift_jaw_contacts: int = 4
    drift_unfollowed_s: float = 2.0  # of open-jaw hops in a row beyond the band: masked as drifting

    def __post_init__(self) -> None:
        for name in ("gain_check", "drift_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidValueError(f"health setting {name} must be true or false, got {getattr(self, name)!r}")
        for name, v in vars(self).items():
            if name in ("gain_check", "drift_compensation"):
                continue
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise InvalidValueError(f"health setting {name} must be a positive number, got {v!r}")
        if self.intermittent_off >= self.intermittent_on or self.noisy_clear_ratio >= self.noisy_ratio:
            raise InvalidValueError("health settings: a fault's clear threshold must be below its raise threshold")


@dataclass(frozen=True, eq=False)
class HopHealth:
    """Per hop (arrays ``(k, rows, cols)``): each taxel's fault, a bit per film at fault, and the films'
    offsets against their neighbours' (``(k, films, rows, cols)`` counts, tracked out of contact: a
    drifting film's grows) and noise RMS (counts)."""

    fault: np.ndarray
    films: np.ndarray
    offset_counts: np.ndarray
    noise_counts: np.ndarray


class HealthMonitor:
    """The health checks of one device's stream, carried from block to block; not thread-safe."""

    def __init__(self, rows: int, cols: int, films: int, hop_s: float, settings: HealthSettings | None = None) -> None:
        self.shape = (rows, cols)
        self.films = films
        self.hop_s = hop_s
        self.settings = settings or HealthSettings()
        st = self.settings
        self._dead_hops = max(1, round(st.dead_after_s / hop_s))
        self._alive_hops = max(1, round(st.alive_after_s / hop_s))
        self._a_int = min(1.0, hop_s / st.intermittent_tau_s)
        self._a_noise = min(1.0, hop_s / st.noise_tau_s)
        self._a_gain = 1.0 / st.gain_observations
        rim = np.zeros(self.shape, np.int8)  # 0 inside, 1 on an edge, 2 at a corner of the face
        rim[[0, -1], :] += 1
        rim[:, [0, -1]] += 1
        self._rim = rim
        # the settings as the compiled core takes them (health_core.health_hops's arguments in order)
        self._numbers = (float(st.min_noise_counts) ** 2, self._a_int, float(st.intermittent_tau_s), float(hop_s),
                         float(st.intermittent_on), float(st.intermittent_off), self._a_noise,
                         2 * math.log(st.noisy_ratio), 2 * math.log(st.noisy_clear_ratio),
                         films == 2 and st.gain_check, self._a_gain, float(st.gain_min_observations),
                         float(st.gain_floor), float(st.gain_scatter), float(st.coherence))
        self.reset()

    def reset(self) -> None:
        f, (r, c) = self.films, self.shape
        self._flat_run = np.zeros((f, r, c))
        self._live_run = np.zeros((f, r, c))
        self._dead = np.zeros((f, r, c), bool)
        self._flat_share = np.zeros((f, r, c))
        self._was_flat = np.zeros((f, r, c), bool)
        self._intermittent = np.zeros((f, r, c), bool)
        self._noise = np.zeros((f, r, c))
        self._noisy = np.zeros((f, r, c), bool)
        self._offset = np.zeros((f, r, c))
        self._offset_seen = np.zeros((f, r, c))
        self._er = np.zeros((r, c))
        self._et = np.zeros((r, c))
        self._obs = np.zeros((r, c))
        self._gain = np.zeros((r, c), bool)  # the last checked hop's answer, for the hops after it
        self._gain_film = np.zeros((r, c), np.int8)
        self._hops = 0

    def gain_departure(self) -> np.ndarray:
        """Each taxel's smoothed log force ratio against its coherent neighbours' ``(rows, cols)``, as the
        gain check last read it: a rigid film's gain moved by g departs by log g, a total film's by -log g."""
        return self._er.copy()

    def update(self, d3_counts2: np.ndarray, mean_counts: np.ndarray, hop_frames: int, ratio: np.ndarray,
               fresh: np.ndarray, total_force_n: np.ndarray, contact: np.ndarray,
               drift_unfollowed: np.ndarray | None = None) -> HopHealth:
        """k hops: ``d3_counts2``, ``mean_counts`` ``(k, 2, taxels)`` as the signal stage summed them; the
        hops' force ratio, fresh-reading mask, total force and contact ``(k, rows, cols)``; the films whose
        drift the compensation does not follow ``(k, 2, taxels)`` (None: none)."""
        k = d3_counts2.shape[0]
        f = self.films
        shape = (k, f, *self.shape)
        d3 = np.ascontiguousarray(d3_counts2[:, 2 - f:], dtype=np.float64).reshape(shape)
        mean = np.ascontiguousarray(mean_counts[:, 2 - f:], dtype=np.float64).reshape(shape)
        fault, films = np.empty((k, *self.shape), np.int8), np.empty((k, *self.shape), np.int8)
        offset, noise = np.empty(shape), np.empty(shape)
        health_core.health_hops(
            d3, mean, 20.0 * max(hop_frames - 3, 1),  # white noise of RMS s: E[(third difference)^2] = 20 s^2
            _as(contact, bool), _as(ratio, np.float64), _as(fresh, bool), _as(total_force_n, np.float64),
            self._rim, self._hops, self._dead_hops, self._alive_hops, *self._numbers,
            self._flat_run, self._live_run, self._dead, self._flat_share, self._was_flat, self._intermittent,
            self._noise, self._noisy, self._offset, self._offset_seen, self._er, self._et, self._obs, self._gain,
            self._gain_film, fault, films, offset, noise)
        self._hops += k
        if drift_unfollowed is not None and drift_unfollowed.any():  # the least fault: where there is no other
            bits = (drift_unfollowed[:, 2 - f:].reshape(shape) * (1 << np.arange(f)).reshape(1, f, 1, 1)).sum(axis=1)
            drifting = (fault == 0) & (bits > 0)
            fault = np.where(drifting, np.int8(TaxelFault.DRIFT), fault)
            films = np.where(drifting, bits, films).astype(np.int8)
        return HopHealth(fault, films, offset, noise)


def _as(a: np.ndarray, dtype) -> np.ndarray:
    """``a`` as the compiled core takes it: C order, of ``dtype`` (a copy only where it is not)."""
    return np.ascontiguousarray(a, dtype=dtype)


def film_names(films_bits: int, films: int) -> list[str]:
    """The names of the films a ``HopHealth.films`` bit mask sets."""
    names = FILM_NAMES[films]
    return [names[i] for i in range(films) if films_bits >> i & 1]


class SignalHealth:
    """The checks that need no calibration (dead, stuck, intermittent, noisy) on raw counts: ``palpate probe``.

    Frames ``(n, rows, cols, films)`` in any blocks; they are cut into hops of
    ``hop_frames`` (the pipeline's hop at the device's rate) and read as the
    pipeline reads them; ``found`` is each film's fault since the start.
    """

    def __init__(self, rows: int, cols: int, films: int, hop_frames: int, hop_s: float,
                 settings: HealthSettings | None = None) -> None:
        import dataclasses

        from feedback.force_window import _film_health_sums

        self._sums = _film_health_sums
        settings = dataclasses.replace(settings or HealthSettings(), gain_check=False)
        self.monitor = HealthMonitor(rows, cols, films, hop_s, settings)
        self.hop_frames = max(1, int(hop_frames))
        self.hops = 0
        self._pending = np.zeros((0, rows, cols, films))
        self.fault = np.zeros((rows, cols), np.int8)  # the latest hop's
        self.films = np.zeros((rows, cols), np.int8)
        self.noise_counts = np.full((films, rows, cols), np.nan)
        self._var_sum = np.zeros((films, rows, cols))
        self._var_n = np.zeros((films, rows, cols), np.int64)

    def add(self, counts: np.ndarray) -> None:
        frames = np.concatenate([self._pending, np.asarray(counts, dtype=np.float64)])
        k = frames.shape[0] // self.hop_frames
        self._pending = frames[k * self.hop_frames:]
        if k == 0:
            return
        rows, cols, films = frames.shape[1:]
        hops = frames[:k * self.hop_frames].reshape(k, self.hop_frames, rows, cols, films)
        hops = np.moveaxis(hops, -1, 2).reshape(k, self.hop_frames, films, rows * cols)
        d3 = np.full((k, films, rows * cols), np.nan)
        level = np.empty((k, films, rows * cols))
        self._sums(hops, d3, level)
        if films == 1:  # the monitor takes both channels of the signal stage, a force-only film twice
            d3, level = np.repeat(d3, 2, axis=1), np.repeat(level, 2, axis=1)
        nan = np.full((k, rows, cols), np.nan)
        no = np.zeros((k, rows, cols), bool)
        h = self.monitor.update(d3, level, self.hop_frames, nan, no, nan, no)
        self.hops += k
        self.fault, self.films = h.fault[-1], h.films[-1]
        # the report's noise RMS: each film's mean square third difference over the whole probe (white
        # noise of RMS s gives 20 s^2 a difference), not the monitor's EWMA of log(var / median), which
        # starts at 0 for the latch and, as a geometric mean, reads a noisy film at 0.7x after 3 s
        own = d3[:, :films]  # the films themselves (a force-only film's second channel is its copy)
        var = np.where(np.isfinite(own), own, 0.0) / (20.0 * max(self.hop_frames - 3, 1))
        self._var_sum += var.sum(axis=0).reshape(self._var_sum.shape)
        self._var_n += np.isfinite(own).sum(axis=0).reshape(self._var_n.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.noise_counts = np.where(self._var_n > 0, np.sqrt(self._var_sum / np.maximum(self._var_n, 1)), np.nan)

    def report(self) -> list[dict]:
        """Each taxel at fault now: name, row, col, films, fault and each film's noise RMS (counts)."""
        out = []
        films = self.monitor.films
        for r, c in np.argwhere(self.fault != 0).tolist():
            out.append({"name": f"r{r}c{c}", "row": r, "col": c, "fault": TaxelFault(int(self.fault[r, c])).text,
                        "films": film_names(int(self.films[r, c]), films),
                        "noise_counts": [None if not np.isfinite(v) else round(float(v), 2)
                                         for v in self.noise_counts[:, r, c]]})
        return out
