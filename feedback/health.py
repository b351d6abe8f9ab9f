"""Sensor health from the signals alone, while in use: dead, stuck, intermittent, noisy, gain-moved and drifting films.

Per hop, vectorised over the hops a block closes (a few array operations per
hop, none per frame), from what the signal stage already summed
(``ClosedHops.d3_counts2``, ``mean_counts``) and from the hop's readings:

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
  the signal stage says which (``ClosedHops.drift_unfollowed``).

A flagged taxel is masked by the pipeline: ``Flag.SENSOR_FAULT``, no modulus, no
class, out of the grasp force and of every alert's counts (docs/pipeline.md).
"""

from __future__ import annotations

import enum
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from devices.errors import InvalidValueError
from devices.types import FILM_NAMES
from feedback.adaptive_window import running_max, running_sum

RAIL_COUNT = 32767
GAIN_EVERY = 4  # the gain check reads every 4th hop (100 ms at the 25 ms hop)
# an offset follows its quiet hops this slowly: over about four grasp cycles (each leaves half a second of
# them), so that a release's tail, which differs with the load, is a constant share and a drift its trend
OFFSET_ALPHA = 1.0 / 80


class TaxelFault(enum.IntEnum):
    """What is wrong with a taxel's film (the worst of its films), 0 when nothing."""

    NONE = 0
    DEAD = 1
    STUCK = 2
    INTERMITTENT = 3
    NOISY = 4
    GAIN = 5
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
        self._er = np.zeros((r, c))
        self._et = np.zeros((r, c))
        self._obs = np.zeros((r, c))
        self._gain = np.zeros((r, c), bool)
        self._gain_before = np.zeros((r, c), bool)  # the last checked hop's answer, for the hops after it
        self._gain_film_before = np.zeros((r, c), np.int8)
        self._hops = 0
        self._offset = np.zeros((f, r, c))
        self._offset_seen = np.zeros((f, r, c))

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
        d3 = d3_counts2[:, 2 - f:].reshape(shape) if f == 1 else d3_counts2.reshape(shape)
        mean = mean_counts[:, 2 - f:].reshape(shape) if f == 1 else mean_counts.reshape(shape)
        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN medians: no neighbour to compare
            var = d3 / (20.0 * max(hop_frames - 3, 1))  # white noise of RMS s: E[(third difference)^2] = 20 s^2
            flat = d3 == 0
            median = _median_of_planes(var)
            # the array's same films show their noise: a film that does not is at fault (a noise-free
            # signal, synthetic or of a board with sub-count noise, is flat at times and proves nothing)
            alive = ((~flat).mean(axis=(2, 3), keepdims=True) >= 0.5) & (median >= self.settings.min_noise_counts ** 2)
            flat_fault = flat & alive
            flat_run = _runs(flat_fault, self._flat_run)
            live_run = _runs(~flat, self._live_run)
            dead = _latch(flat_run >= self._dead_hops, live_run >= self._alive_hops, self._dead)
            # dropouts: the onsets of flat stretches, as a rate (onsets per hop) smoothed over intermittent_tau_s
            was_flat = np.concatenate([self._was_flat[None], flat_fault[:-1]])
            onsets = flat_fault & ~was_flat
            share = _ewma(onsets.astype(float), np.broadcast_to(alive, shape), self._a_int, self._flat_share)
            per_tau = share * self.settings.intermittent_tau_s / self.hop_s  # onsets within the last tau
            intermittent = _latch(per_tau >= self.settings.intermittent_on, per_tau < self.settings.intermittent_off,
                                  self._intermittent)
            lv = np.log(var / median)
            seen = np.isfinite(lv) & ~flat
            noise = _ewma(np.where(seen, lv, 0.0), seen, self._a_noise, self._noise)
            noisy = _latch(noise > 2 * math.log(self.settings.noisy_ratio),
                           noise < 2 * math.log(self.settings.noisy_clear_ratio), self._noisy)
            # the offset against the neighbours' (out of contact a release's tail is common to a neighbourhood,
            # a film's own drift is not), tracked only while no neighbour is in contact: never under a held
            # grasp, but while the jaw is open even on a taxel whose own drift reads as a contact
            around = _neighbour_mean(mean.reshape(k * f, *self.shape)).reshape(shape)
            quiet = ~_neighbour_any(contact)[:, None] & ~flat & np.isfinite(around)
            offset = _ewma(np.where(quiet, mean - around, 0.0), quiet, OFFSET_ALPHA, self._offset)
            offset_seen = self._offset_seen + running_sum(quiet)
            if f == 2 and self.settings.gain_check:
                # every GAIN_EVERY-th hop of the stream: a window's reading changes little in a few hops
                picked = np.flatnonzero((self._hops + np.arange(k)) % GAIN_EVERY == 0)
                if len(picked):
                    gain_picked, film_picked = self._gain_check(ratio[picked], fresh[picked], total_force_n[picked],
                                                                contact[picked])
                else:
                    gain_picked = film_picked = np.zeros((1, *self.shape), np.int8)
                at = np.searchsorted(picked, np.arange(k), side="right") - 1  # the latest checked hop
                before = at < 0
                gain = np.where(before[:, None, None], self._gain_before, gain_picked[np.maximum(at, 0)])
                gain_film = np.where(before[:, None, None], self._gain_film_before, film_picked[np.maximum(at, 0)])
                if len(picked):
                    self._gain_before, self._gain_film_before = gain_picked[-1], film_picked[-1]
            else:
                gain, gain_film = np.zeros((k, *self.shape), bool), None
            self._hops += k
        self._flat_run, self._live_run, self._dead = flat_run[-1], live_run[-1], dead[-1]
        self._flat_share, self._intermittent, self._was_flat = share[-1], intermittent[-1], flat_fault[-1]
        self._noise, self._noisy, self._offset, self._offset_seen = noise[-1], noisy[-1], offset[-1], offset_seen[-1]
        drifting = None if drift_unfollowed is None else drift_unfollowed[:, 2 - f:].reshape(shape)
        return self._combine(dead, mean, intermittent, noisy, gain, gain_film, drifting,
                             np.where(offset_seen > 0, offset, np.nan), np.sqrt(np.exp(noise) * median))

    def _gain_check(self, ratio, fresh, total_force_n, contact):
        """(gain moved (k, rows, cols), the film at fault: 0 rigid, 1 total)."""
        st = self.settings
        lr = np.log(np.where(fresh & (ratio > 0), ratio, np.nan))
        lt = np.log(np.where(contact & (total_force_n > 0), total_force_n, np.nan))
        nr, nt = _neighbours(lr), _neighbours(lt)
        mr, mt = _nanmedian(nr, axis=1), _nanmedian(nt, axis=1)
        spread = _nanmedian(np.abs(nr - mr[:, None]), axis=1)
        dr, dt = lr - mr, lt - mt
        obs = (np.isfinite(dr) & np.isfinite(dt) & (np.isfinite(nr).sum(axis=1) >= 3) & (spread < st.coherence))
        er = _ewma(np.where(obs, dr, 0.0), obs, self._a_gain, self._er)
        et = _ewma(np.where(obs, dt, 0.0), obs, self._a_gain, self._et)
        n_obs = self._obs + running_sum(obs)
        enough = n_obs >= st.gain_min_observations
        # the total's departure relative to the taxels of the same rim position (the rim carries more load)
        et_rim = et.copy()
        for where in range(3):
            at = self._rim == where
            if not at.any():  # an array too small to have an inside (or edges between its corners)
                continue
            seen = enough[:, at]
            med = _nanmedian(np.where(seen, et[:, at], np.nan), axis=1)
            et_rim[:, at] -= np.nan_to_num(med)[:, None]
        departures = np.where(enough, er, np.nan).reshape(er.shape[0], -1)
        mad = _nanmedian(np.abs(departures - _nanmedian(departures, axis=1, keepdims=True)), axis=1)
        limit = np.maximum(st.gain_floor, st.gain_scatter * 1.4826 * np.nan_to_num(mad))[:, None, None]
        moved = enough & (np.abs(er) > limit) & (er * et_rim < 0.25 * er * er)
        gain = _latch(moved, ~enough | (np.abs(er) < 0.6 * limit), self._gain)
        self._er, self._et, self._obs, self._gain = er[-1], et[-1], n_obs[-1], gain[-1]
        return gain, (er * et_rim < -0.5 * er * er).astype(np.int8)

    def _combine(self, dead, mean, intermittent, noisy, gain, gain_film, drifting, offset, noise_rms) -> HopHealth:
        """Each taxel's worst fault and the films it is on (bit 0 the first film)."""
        level = np.abs(mean)
        per_film = np.zeros(dead.shape, np.int8)  # (k, films, rows, cols)
        for code, where in ((TaxelFault.DRIFT, drifting), (TaxelFault.GAIN, None), (TaxelFault.NOISY, noisy),
                            (TaxelFault.INTERMITTENT, intermittent),
                            (TaxelFault.STUCK, dead & (level >= 0.5) & (level < RAIL_COUNT - 1)),
                            (TaxelFault.DEAD, dead & ((level < 0.5) | (level >= RAIL_COUNT - 1)))):
            if where is None and code is TaxelFault.DRIFT:
                continue
            if where is None:
                if gain_film is None:
                    continue
                where = np.stack([gain & (gain_film == 0), gain & (gain_film == 1)], axis=1)
            per_film = np.where(where, np.int8(code), per_film)  # the worst (lowest code) last
        present = np.where(per_film == 0, 99, per_film)
        worst = present.min(axis=1)
        fault = np.where(worst == 99, 0, worst).astype(np.int8)
        bits = (1 << np.arange(self.films, dtype=np.int8)).reshape(1, -1, 1, 1)
        films = ((per_film == fault[:, None]) & (fault[:, None] > 0)).astype(np.int8)
        films = (films * bits).sum(axis=1).astype(np.int8)
        return HopHealth(fault, films, offset, noise_rms)


def film_names(films_bits: int, films: int) -> list[str]:
    """The names of the films a ``HopHealth.films`` bit mask sets."""
    names = FILM_NAMES[films]
    return [names[i] for i in range(films) if films_bits >> i & 1]


def _nanmedian(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """The median along ``axis`` of the finite values (NaN where there is none): ``np.nanmedian``'s answer
    by one sort (NaN sorts last), without its masked arrays, which cost ten times more here."""
    if a.shape[axis] == 0:  # nothing to take the median of
        shape = list(a.shape)
        shape[axis] = 1
        out = np.full(shape, np.nan)
        return out if keepdims else np.squeeze(out, axis=axis)
    a = np.sort(a, axis=axis)
    n = np.isfinite(a).sum(axis=axis, keepdims=True)
    lo = np.take_along_axis(a, np.maximum((n - 1) // 2, 0), axis=axis)
    hi = np.take_along_axis(a, np.maximum(n // 2, 0) - (n == 0), axis=axis)
    out = np.where(n > 0, 0.5 * (lo + hi), np.nan)
    return out if keepdims else np.squeeze(out, axis=axis)


def _median_of_planes(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=(2, 3), keepdims=True)`` of ``(k, films, rows, cols)``: numpy's own steps (one
    partition at the middle and the last place, the mean of the middle pair, NaN if a NaN sorts last),
    the same numbers without its generic reduction's Python (a tenth of a live hop's health check)."""
    k, f = a.shape[:2]
    flat = a.reshape(k, f, -1)
    n = flat.shape[-1]
    part = np.partition(flat, [(n - 1) // 2, n // 2, n - 1], axis=-1)
    median = (part[..., (n - 1) // 2] + part[..., n // 2]) / 2.0
    median = np.where(np.isnan(part[..., -1]), np.nan, median)
    return median.reshape(k, f, 1, 1)


def _neighbour_mean(a: np.ndarray) -> np.ndarray:
    """``(k, rows, cols)``: the mean of each taxel's finite neighbours (NaN where it has none)."""
    k, rows, cols = a.shape
    padded = np.zeros((k, rows + 2, cols + 2))
    have = np.zeros((k, rows + 2, cols + 2))
    finite = np.isfinite(a)
    padded[:, 1:-1, 1:-1] = np.where(finite, a, 0.0)
    have[:, 1:-1, 1:-1] = finite
    total, n = np.zeros(a.shape), np.zeros(a.shape)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                total += padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
                n += have[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / n, np.nan)


def _neighbour_any(a: np.ndarray) -> np.ndarray:
    """``(k, rows, cols)`` bool: whether any of each taxel's 8 neighbours is set."""
    k, rows, cols = a.shape
    padded = np.zeros((k, rows + 2, cols + 2), bool)
    padded[:, 1:-1, 1:-1] = a
    out = np.zeros(a.shape, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                out |= padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
    return out


def _neighbours(a: np.ndarray) -> np.ndarray:
    """``(k, 8, rows, cols)``: each taxel's 8 neighbours, NaN beyond the array."""
    k, rows, cols = a.shape
    padded = np.full((k, rows + 2, cols + 2), np.nan)
    padded[:, 1:-1, 1:-1] = a
    return np.stack([padded[:, 1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
                     for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc], axis=1)


def _ewma(x: np.ndarray, seen: np.ndarray, alpha: float, previous: np.ndarray) -> np.ndarray:
    """``e[j] = e[j-1] + alpha seen[j] (x[j] - e[j-1])`` along axis 0 from ``previous``, vectorised.

    Unrolled, ``e[j] = P[j] (e[-1] + sum_i alpha seen[i] x[i] / P[i])`` with ``P`` the running product
    of ``1 - alpha seen``: taken over stretches short enough that ``P`` stays above e^-20.
    """
    k = x.shape[0]
    out = np.empty(np.broadcast_shapes(x.shape, seen.shape))
    alpha = min(alpha, 0.999)
    if k and np.all(seen):  # every hop seen: the plain recursion, one C loop (scipy's lfilter)
        start = ((1.0 - alpha) * np.broadcast_to(previous, out.shape[1:]))[None]
        if k == 1:  # a live block's one hop: lfilter's one step, alpha x + (1 - alpha) e, without its call
            return alpha * np.broadcast_to(x, out.shape) + start
        return lfilter([alpha], [1.0, alpha - 1.0], np.broadcast_to(x, out.shape), axis=0, zi=start)[0]
    log_keep = math.log1p(-alpha)
    step = max(1, int(20.0 / -log_keep))
    e = previous
    for a in range(0, k, step):
        s = seen[a:a + step]
        p = np.exp(running_sum(s) * log_keep)
        out[a:a + step] = p * (e + running_sum(np.where(s, alpha * x[a:a + step], 0.0) / p))
        e = out[min(k, a + step) - 1]
    return out


def _runs(condition: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """How many hops in a row ``condition`` has held at each hop (axis 0), carrying ``previous``."""
    k = condition.shape[0]
    if k == 1:  # a live block's one hop: the same numbers, one numpy call
        return np.where(condition, previous + 1, 0)
    index = np.arange(1, k + 1, dtype=np.int32).reshape(-1, *([1] * (condition.ndim - 1)))
    last_false = running_max(np.where(condition, np.int32(0), index))
    return index - last_false + np.where(last_false == 0, previous, 0)


def _latch(on: np.ndarray, off: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Raised from a hop where ``on`` holds until one where ``off`` holds (and ``on`` does not)."""
    k = on.shape[0]
    if k == 1:  # a live block's one hop: the same answer, two numpy calls
        return np.where(on, True, np.where(off, False, previous))
    index = np.arange(1, k + 1, dtype=np.int32).reshape(-1, *([1] * (on.ndim - 1)))
    last_on = running_max(np.where(on, index, np.int32(0)))
    last_off = running_max(np.where(off & ~on, index, np.int32(0)))
    return np.where((last_on == 0) & (last_off == 0), previous, last_on > last_off)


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
