"""Audio-cue decisions and a PCM synthesiser (numpy only; playing belongs to the app).

Two kinds of sound:

- the continuous tone (``Tone``): pitch from the log modulus of the stiffest
  contacted taxel, loudness from the grasp force, silent without a contacted
  taxel that has a reading;
- one-shot cues (``Cue``): each alert kind's own sound, with its own policy
  (``feedback.alerts``: ``cue`` on raising, repeating while it lasts if it says
  so, ``clear_cue`` on clearing). ``CueDecider`` turns alert edges into cues
  with rate limiting: at most one cue per ``min_gap_s``, the most urgent first.

``Synthesizer.render`` turns a tone and cues into float32 PCM at 48 kHz, phase
continuous across calls so that blocks join without clicks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback.alerts import CuePolicy, Sound, alert_kind, alert_kinds, sounds
from feedback.types import Alert, Cue, Flag, Tone

_OK = int(Flag.OK)  # a plain int: numpy compares arrays with an IntEnum member several times slower

PCM_RATE_HZ = 48000


@dataclass(frozen=True)
class CueSettings:
    """The tone's mapping and the gap between two cues (s); each kind's cue policy is its own."""

    pitch_low_hz: float = 220.0
    pitch_high_hz: float = 880.0
    modulus_low_kpa: float = 5.0
    modulus_high_kpa: float = 500.0
    gain_min: float = 0.25
    gain_full_force_n: float = 5.0
    min_gap_s: float = 0.4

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
    usable = contact & (flag == _OK) & np.isfinite(modulus_kpa)
    stiffest = np.max(np.where(usable, modulus_kpa, -np.inf), axis=(1, 2))
    if not live or not (stiffest > 0).any():
        return [_SILENT] * len(stiffest)
    force = np.where(np.isfinite(grasp_force_n), grasp_force_n, 0.0)
    gain = settings.gain_min + (1.0 - settings.gain_min) * np.clip(force / settings.gain_full_force_n, 0, 1)
    # settings.pitch_hz, inlined (the same arithmetic)
    low, octaves = settings.pitch_low_hz, settings.pitch_high_hz / settings.pitch_low_hz
    lo, hi = math.log(settings.modulus_low_kpa), math.log(settings.modulus_high_kpa)
    log = math.log
    return [Tone(low * octaves ** min(max((log(e) - lo) / (hi - lo), 0.0), 1.0), g) if e > 0 else _SILENT
            for e, g in zip(stiffest.tolist(), gain.tolist(), strict=True)]


_SILENT = Tone(0.0, 0.0)


class CueDecider:
    """Alert edges in, rate-limited one-shot cues out (one update per pipeline hop)."""

    def __init__(self, settings: CueSettings | None = None) -> None:
        self.settings = settings or CueSettings()
        self._policy: dict[str, CuePolicy] = {}
        self._kinds = {}
        for kind in alert_kinds():
            self._kinds[kind.name] = kind
            for policy in (kind.cue, kind.clear_cue):
                if policy is not None:
                    self._policy[policy.sound.name] = policy
        self.reset()

    def _kind(self, name: str):
        kind = self._kinds.get(name)
        return kind if kind is not None else alert_kind(name)

    def reset(self) -> None:
        self._seen_active: tuple[Alert, ...] | None = None  # the active alerts last seen with nothing waiting
        self._repeats: list[tuple[str, float]] = []  # ... and their repeating cues (sound, every s)
        self._pending: dict[str, float] = {}  # sound -> when it was decided
        self._last: dict[str, float] = {}
        self._last_any = -math.inf

    def update(self, t_s: float, active: tuple[Alert, ...], edges: tuple[Alert, ...]) -> tuple[Cue, ...]:
        if not edges and not self._pending and t_s >= self._last_any:
            # nothing waits and nothing new: only a repeating cue of an active alert can sound
            if active is not self._seen_active:  # the monitor hands the same tuple while nothing changes
                self._seen_active = active
                self._repeats = [(cue.sound.name, cue.repeat_s) for cue in (self._kind(a.kind).cue for a in active)
                                 if cue is not None and cue.repeat_s is not None]
            last = self._last
            for name, every in self._repeats:
                if t_s - last.get(name, -math.inf) >= every:
                    break  # due: the whole decision below
            else:
                return ()
        if t_s < self._last_any:  # the clock went back (a new stream): start afresh
            self._last.clear()
            self._last_any = -math.inf
        for e in edges:
            kind = self._kind(e.kind)
            raise_cue, clear_cue = kind.cue, kind.clear_cue
            if e.active:
                if raise_cue is not None and (
                        t_s - self._last.get(raise_cue.sound.name, -math.inf) >= raise_cue.min_interval_s):
                    self._pending.setdefault(raise_cue.sound.name, t_s)
                if clear_cue is not None:
                    self._pending.pop(clear_cue.sound.name, None)
            else:
                if raise_cue is not None:
                    self._pending.pop(raise_cue.sound.name, None)
                if clear_cue is not None:
                    self._pending[clear_cue.sound.name] = t_s
        for a in active:
            kind = self._kind(a.kind)
            cue = kind.cue
            if kind.clear_cue is not None:  # raised again before its clearing sound could play
                self._pending.pop(kind.clear_cue.sound.name, None)
            if cue is not None and cue.repeat_s is not None and (
                    t_s - self._last.get(cue.sound.name, -math.inf) >= cue.repeat_s):
                self._pending.setdefault(cue.sound.name, t_s)
        for sound, since in list(self._pending.items()):
            if t_s - since > self._policy[sound].stale_s:
                del self._pending[sound]
        if not self._pending or t_s - self._last_any < self.settings.min_gap_s:
            return ()
        sound = min(self._pending, key=lambda name: (self._policy[name].priority, name))
        del self._pending[sound]
        self._last[sound] = t_s
        self._last_any = t_s
        return (Cue(sound, t_s),)


def _cue_waveform(sound: Sound, rate_hz: int) -> np.ndarray:
    """One cue's PCM: its notes with 5 ms raised-cosine edges (no clicks)."""
    out = np.zeros(int(math.ceil(sound.duration_s * rate_hz)))
    ramp = int(0.005 * rate_hz)
    for note in sound.notes:
        freq, start, dur, harsh = note.freq_hz, note.start_s, note.duration_s, note.harsh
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
        self._waves = {name: _cue_waveform(sound, sample_rate_hz) for name, sound in sounds().items()}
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
            self._voices.append((self._waves[cue.sound], 0))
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
