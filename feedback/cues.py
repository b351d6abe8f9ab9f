"""Audio-cue decisions and a PCM synthesiser (numpy only; playing belongs to the app).

Two kinds of sound:

- the continuous tone (``Tone``): pitch from the log modulus of the stiffest
  contacted taxel, loudness from the grasp force, silent without a contacted
  taxel that has a reading;
- one-shot cues (``Cue``): hard inclusion found, overforce (repeating while it
  lasts), sensor lost (repeating), sensor back. ``CueDecider`` turns alert edges
  into cues with rate limiting: at most one cue per ``min_gap_s``, the most
  urgent first, and each kind no more often than its own interval.

``Synthesizer.render`` turns a tone and cues into float32 PCM at 48 kHz, phase
continuous across calls so that blocks join without clicks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback.types import Alert, AlertKind, Cue, CueKind, Flag, Tone

PCM_RATE_HZ = 48000

PRIORITY = (CueKind.OVERFORCE, CueKind.SENSOR_LOST, CueKind.SENSOR_BACK, CueKind.HARD_INCLUSION)


@dataclass(frozen=True)
class CueSettings:
    """The sound mapping and the rate limits (s)."""

    pitch_low_hz: float = 220.0
    pitch_high_hz: float = 880.0
    modulus_low_kpa: float = 5.0
    modulus_high_kpa: float = 500.0
    gain_min: float = 0.25
    gain_full_force_n: float = 5.0
    min_gap_s: float = 0.4
    overforce_repeat_s: float = 1.0
    sensor_lost_repeat_s: float = 3.0
    hard_inclusion_interval_s: float = 2.0
    hard_inclusion_stale_s: float = 1.0

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidValueError(f"cue setting {name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.pitch_low_hz < self.pitch_high_hz < PCM_RATE_HZ / 2:
            raise InvalidValueError("cue settings need 0 < pitch_low_hz < pitch_high_hz < 24000")
        if not 0 < self.modulus_low_kpa < self.modulus_high_kpa:
            raise InvalidValueError("cue settings need 0 < modulus_low_kpa < modulus_high_kpa")
        if not 0 <= self.gain_min <= 1 or self.gain_full_force_n <= 0:
            raise InvalidValueError("cue settings need 0 <= gain_min <= 1 and gain_full_force_n > 0")

    def pitch_hz(self, modulus_kpa: float) -> float:
        """Log-modulus to log-pitch, linear in octaves, clamped to the pitch range."""
        lo, hi = math.log(self.modulus_low_kpa), math.log(self.modulus_high_kpa)
        u = min(max((math.log(modulus_kpa) - lo) / (hi - lo), 0.0), 1.0)
        return self.pitch_low_hz * (self.pitch_high_hz / self.pitch_low_hz) ** u


def tone_for(settings: CueSettings, modulus_kpa: np.ndarray, flag: np.ndarray,
             contact: np.ndarray, grasp_force_n: float, live: bool = True) -> Tone:
    """The continuous tone for one map: the stiffest contacted taxel with a reading sets the pitch."""
    usable = contact & (flag == Flag.OK) & np.isfinite(modulus_kpa)
    if not live or not usable.any():
        return Tone(0.0, 0.0)
    stiffest = float(np.max(modulus_kpa[usable]))
    force = grasp_force_n if math.isfinite(grasp_force_n) else 0.0
    u = min(max(force / settings.gain_full_force_n, 0.0), 1.0)
    return Tone(settings.pitch_hz(stiffest), settings.gain_min + (1.0 - settings.gain_min) * u)


def tones_for(settings: CueSettings, modulus_kpa: np.ndarray, flag: np.ndarray,
              contact: np.ndarray, grasp_force_n: np.ndarray, live: bool = True) -> list[Tone]:
    """``tone_for`` of k maps at once (arrays ``(k, rows, cols)``, grasp ``(k,)``)."""
    usable = contact & (flag == Flag.OK) & np.isfinite(modulus_kpa)
    stiffest = np.max(np.where(usable, modulus_kpa, -np.inf), axis=(1, 2))
    force = np.where(np.isfinite(grasp_force_n), grasp_force_n, 0.0)
    gain = settings.gain_min + (1.0 - settings.gain_min) * np.clip(force / settings.gain_full_force_n, 0, 1)
    return [Tone(settings.pitch_hz(float(e)), float(g)) if live and e > 0 else Tone(0.0, 0.0)
            for e, g in zip(stiffest, gain, strict=True)]


_ALERT_CUE = {
    AlertKind.OVERFORCE: CueKind.OVERFORCE,
    AlertKind.SENSOR_LOST: CueKind.SENSOR_LOST,
    AlertKind.HARD_INCLUSION: CueKind.HARD_INCLUSION,
}


class CueDecider:
    """Alert edges in, rate-limited one-shot cues out (one update per pipeline hop)."""

    def __init__(self, settings: CueSettings | None = None) -> None:
        self.settings = settings or CueSettings()
        self._repeat = {CueKind.OVERFORCE: self.settings.overforce_repeat_s,
                        CueKind.SENSOR_LOST: self.settings.sensor_lost_repeat_s}
        self.reset()

    def reset(self) -> None:
        self._pending: dict[CueKind, float] = {}
        self._last: dict[CueKind, float] = {}
        self._last_any = -math.inf

    def _repeat_s(self, kind: CueKind) -> float:
        return self._repeat.get(kind, math.inf)

    def update(self, time_s: float, active: tuple[Alert, ...], edges: tuple[Alert, ...]) -> tuple[Cue, ...]:
        st = self.settings
        if time_s < self._last_any:  # the clock went back (device restarted): start afresh
            self._last.clear()
            self._last_any = -math.inf
        for e in edges:
            kind = _ALERT_CUE[e.kind]
            if e.active:
                if kind is CueKind.HARD_INCLUSION and (
                    time_s - self._last.get(kind, -math.inf) < st.hard_inclusion_interval_s
                ):
                    continue
                self._pending.setdefault(kind, time_s)
            else:
                self._pending.pop(kind, None)
                if kind is CueKind.SENSOR_LOST:
                    self._pending[CueKind.SENSOR_BACK] = time_s
        active_kinds = {_ALERT_CUE[a.kind] for a in active}
        if CueKind.SENSOR_LOST in active_kinds:
            self._pending.pop(CueKind.SENSOR_BACK, None)
        for kind in (CueKind.OVERFORCE, CueKind.SENSOR_LOST):
            if kind in active_kinds and time_s - self._last.get(kind, -math.inf) >= self._repeat_s(kind):
                self._pending.setdefault(kind, time_s)
        stale = self._pending.get(CueKind.HARD_INCLUSION)
        if stale is not None and time_s - stale > st.hard_inclusion_stale_s:
            del self._pending[CueKind.HARD_INCLUSION]
        if not self._pending or time_s - self._last_any < st.min_gap_s:
            return ()
        kind = next(k for k in PRIORITY if k in self._pending)
        del self._pending[kind]
        self._last[kind] = time_s
        self._last_any = time_s
        return (Cue(kind, time_s),)


# One-shot cue sounds: (frequency Hz, start s, duration s, odd harmonics?)
CUE_SOUNDS: dict[CueKind, tuple[tuple[float, float, float, bool], ...]] = {
    CueKind.HARD_INCLUSION: ((1320.0, 0.0, 0.06, False), (1760.0, 0.10, 0.06, False)),
    CueKind.OVERFORCE: ((660.0, 0.0, 0.08, True), (660.0, 0.12, 0.08, True), (660.0, 0.24, 0.08, True)),
    CueKind.SENSOR_LOST: ((880.0, 0.0, 0.15, False), (440.0, 0.20, 0.15, False)),
    CueKind.SENSOR_BACK: ((440.0, 0.0, 0.10, False), (880.0, 0.14, 0.10, False)),
}


def _cue_waveform(kind: CueKind, rate_hz: int) -> np.ndarray:
    parts = CUE_SOUNDS[kind]
    length = int(math.ceil(max(s + d for _, s, d, _ in parts) * rate_hz))
    out = np.zeros(length)
    ramp = int(0.005 * rate_hz)
    for freq, start, dur, harsh in parts:
        n = int(round(dur * rate_hz))
        t = np.arange(n) / rate_hz
        wave = np.sin(2 * np.pi * freq * t)
        if harsh:
            wave = wave + np.sin(2 * np.pi * 3 * freq * t) / 3 + np.sin(2 * np.pi * 5 * freq * t) / 5
            wave /= 1.5
        env = np.ones(n)
        k = min(ramp, n // 2)
        if k:
            rc = 0.5 - 0.5 * np.cos(np.pi * np.arange(k) / k)
            env[:k], env[n - k:] = rc, rc[::-1]
        i = int(round(start * rate_hz))
        out[i:i + n] += wave * env
    return out


class Synthesizer:
    """Render the tone and cues to mono float32 PCM in [-1, 1], phase-continuous across calls.

    Gain changes are slew-limited (full scale in ``ramp_s``) so nothing clicks;
    pitch changes keep the phase. Cues start at the beginning of the render
    call that receives them and may run on into later calls.
    """

    def __init__(self, sample_rate_hz: int = PCM_RATE_HZ, tone_level: float = 0.5,
                 cue_level: float = 0.5, ramp_s: float = 0.005) -> None:
        if not (isinstance(sample_rate_hz, int) and 8000 <= sample_rate_hz <= 192000):
            raise InvalidValueError(f"sample_rate_hz must be an integer in 8000..192000, got {sample_rate_hz!r}")
        self.sample_rate_hz = sample_rate_hz
        self.tone_level = tone_level
        self.cue_level = cue_level
        self._ramp = max(1, int(ramp_s * sample_rate_hz))
        self._waves = {k: _cue_waveform(k, sample_rate_hz) for k in CueKind}
        self.reset()

    def reset(self) -> None:
        self._phase = 0.0
        self._gain = 0.0
        self._voices: list[tuple[np.ndarray, int]] = []

    def render(self, n_samples: int, tone: Tone, cues: tuple[Cue, ...] | list[Cue] = ()) -> np.ndarray:
        if not (isinstance(n_samples, int | np.integer) and n_samples >= 0):
            raise InvalidValueError(f"n_samples must be an integer >= 0, got {n_samples!r}")
        n = int(n_samples)
        pitch = float(tone.pitch_hz) if math.isfinite(tone.pitch_hz) and tone.pitch_hz > 0 else 0.0
        target = float(tone.gain) if pitch > 0 and math.isfinite(tone.gain) else 0.0
        target = min(max(target, 0.0), 1.0)
        # Slew-limited gain: at most 1/ramp per sample, the same however the calls are cut.
        limit = np.arange(1, n + 1) / self._ramp
        gain = self._gain + np.clip(target - self._gain, -limit, limit)
        if n:
            self._gain = float(gain[-1])
        step = 2 * np.pi * pitch / self.sample_rate_hz
        phase = self._phase + step * np.arange(1, n + 1)
        out = self.tone_level * gain * np.sin(phase)
        if n:
            self._phase = float(np.fmod(phase[-1], 2 * np.pi))
        for cue in cues:
            self._voices.append((self._waves[cue.kind], 0))
        live = []
        for wave, pos in self._voices:
            m = min(n, len(wave) - pos)
            out[:m] += self.cue_level * wave[pos:pos + m]
            if pos + m < len(wave):
                live.append((wave, pos + m))
        self._voices = live
        return np.clip(out, -1.0, 1.0).astype(np.float32)


def to_int16(pcm: np.ndarray) -> np.ndarray:
    """Float PCM in [-1, 1] to int16 (clipped)."""
    return np.round(np.clip(np.asarray(pcm, dtype=np.float64), -1.0, 1.0) * 32767.0).astype(np.int16)
