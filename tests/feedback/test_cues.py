"""Cue decisions (mapping, rate limits) and the PCM synthesiser (pitch by FFT, continuity)."""

import math

import numpy as np
import pytest

from devices.errors import InvalidValueError
from feedback.alerts import sounds
from feedback.cues import (
    PCM_RATE_HZ,
    CueDecider,
    CueSettings,
    Synthesizer,
    to_int16,
    tone_for,
    tones_for,
)
from feedback.types import Alert, AlertState, Cue, Flag, Tone

SHAPE = (16, 8)


def peak_hz(pcm, rate=PCM_RATE_HZ):
    spec = np.abs(np.fft.rfft(pcm * np.hanning(len(pcm))))
    k = int(np.argmax(spec))
    # parabolic interpolation of the peak on a log spectrum
    a, b, c = np.log(spec[k - 1:k + 2])
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) * rate / len(pcm)


def test_pitch_maps_log_modulus_and_loudness_maps_force():
    st = CueSettings()
    assert st.pitch_hz(st.modulus_low_kpa) == pytest.approx(220.0)
    assert st.pitch_hz(st.modulus_high_kpa) == pytest.approx(880.0)
    assert st.pitch_hz(50.0) == pytest.approx(440.0)  # geometric middle: one octave up
    assert st.pitch_hz(1.0) == pytest.approx(220.0) and st.pitch_hz(1e5) == pytest.approx(880.0)
    e = np.full(SHAPE, 20.0)
    e[3, 3] = 200.0
    flag = np.zeros(SHAPE, np.int8)
    contact = np.ones(SHAPE, bool)
    tone = tone_for(st, e, flag, contact, 2.5)
    assert tone.pitch_hz == pytest.approx(st.pitch_hz(200.0))
    assert tone.gain == pytest.approx(0.25 + 0.75 * 0.5)
    contact[3, 3] = False  # the stiffest taxel leaves contact: pitch follows the rest
    assert tone_for(st, e, flag, contact, 2.5).pitch_hz == pytest.approx(st.pitch_hz(20.0))
    assert tone_for(st, e, flag, np.zeros(SHAPE, bool), 2.5) == Tone(0.0, 0.0)
    assert tone_for(st, e, np.full(SHAPE, Flag.NO_READING, np.int8), contact, 2.5).gain == 0.0
    assert tone_for(st, e, flag, contact, 2.5, live=False).gain == 0.0
    # the batch form agrees map by map
    k_e = np.stack([e, e, e])
    k_flag = np.stack([flag, flag, np.full(SHAPE, Flag.NO_READING, np.int8)])
    k_contact = np.stack([contact, np.zeros(SHAPE, bool), contact])
    grasp = np.array([2.5, 9.0, 1.0])
    assert tones_for(st, k_e, k_flag, k_contact, grasp) == [
        tone_for(st, k_e[i], k_flag[i], k_contact[i], grasp[i]) for i in range(3)]


@pytest.mark.parametrize("modulus_kpa", [8.0, 50.0, 300.0])
def test_pcm_has_the_mapped_pitch(modulus_kpa):
    st = CueSettings()
    want = st.pitch_hz(modulus_kpa)
    synth = Synthesizer()
    pcm = synth.render(PCM_RATE_HZ, Tone(want, 0.8))
    assert pcm.dtype == np.float32 and pcm.shape == (PCM_RATE_HZ,)
    assert peak_hz(pcm[2400:]) == pytest.approx(want, abs=0.5)
    assert np.abs(pcm).max() == pytest.approx(0.4, abs=0.01)  # tone level 0.5 x gain 0.8


def test_pcm_is_phase_continuous_across_calls():
    tone = Tone(523.25, 0.6)
    whole = Synthesizer().render(48000, tone)
    s = Synthesizer()
    parts = np.concatenate([s.render(n, tone) for n in [1, 479, 480, 4000, 43040]])
    np.testing.assert_allclose(parts, whole, atol=2e-6)
    # a pitch change keeps the waveform continuous: no sample-to-sample jump beyond the slope
    s = Synthesizer()
    a = s.render(4800, Tone(440.0, 0.6))
    b = s.render(4800, Tone(660.0, 0.6))
    joint = np.concatenate([a, b])
    assert np.abs(np.diff(joint)).max() < 2 * math.pi * 660 / 48000 * 0.31


def test_silence_and_cue_sounds():
    s = Synthesizer()
    assert not s.render(4800, Tone(0.0, 0.0)).any()
    pcm = s.render(9600, Tone(0.0, 0.0), [Cue("stiff_spot", 0.0)])
    assert peak_hz(pcm[:2880]) == pytest.approx(1320.0, abs=5)  # 0-60 ms
    assert peak_hz(pcm[4800:7680]) == pytest.approx(1760.0, abs=5)  # 100-160 ms
    rest = s.render(48000, Tone(0.0, 0.0))
    assert not rest.any()  # the cue ended inside the first call
    long = Synthesizer()
    first = long.render(480, Tone(0.0, 0.0), [Cue("sensor_lost", 0.0)])
    later = long.render(48000, Tone(0.0, 0.0))
    assert first.any() and later[:12000].any()  # a cue runs on into later calls
    i16 = to_int16(np.array([-2.0, -1.0, 0.0, 0.5, 1.0]))
    assert i16.tolist() == [-32767, -32767, 0, 16384, 32767]


@pytest.mark.parametrize("name", sorted(sounds()))
def test_every_cue_plays_its_documented_notes(name):
    """Each note of each kind's sound, by FFT over the note's own time: the pitch docs/pipeline.md lists."""
    sound = sounds()[name]
    pcm = Synthesizer().render(int(PCM_RATE_HZ * (sound.duration_s + 0.05)), Tone(), [Cue(name, 0.0)])
    for note in sound.notes:
        a = int((note.start_s + 0.01) * PCM_RATE_HZ)
        b = int((note.start_s + note.duration_s - 0.01) * PCM_RATE_HZ)
        assert peak_hz(pcm[a:b]) == pytest.approx(note.freq_hz, abs=15), (name, note)


def _alert(kind, active=True, t=0.0):
    return Alert(kind, AlertState.RAISED if active else AlertState.CLEARED, t, kind)


def test_cue_decisions_repeat_and_rate_limit():
    d = CueDecider(CueSettings(min_gap_s=0.4))
    over = _alert("overforce")
    spot = _alert("stiff_spot")
    out = []
    t = 0.0
    while t < 3.0 + 1e-9:
        edges = ()
        if abs(t) < 1e-9:
            edges = (over, spot)
        active = (over, spot) if t < 2.5 else ()
        if abs(t - 2.5) < 1e-9:
            edges = (_alert("overforce", False, t), _alert("stiff_spot", False, t))
        out += [(round(c.t_s, 2), c.sound) for c in d.update(t, active, edges)]
        t = round(t + 0.05, 10)
    # overforce first (most urgent), the stiff spot after the minimum gap, overforce every second
    assert out == [(0.0, "overforce"), (0.4, "stiff_spot"), (1.0, "overforce"), (2.0, "overforce")]


def test_vessel_repeats_while_it_lasts_and_outranks_a_stiff_spot():
    d = CueDecider()
    vessel, spot = _alert("vessel"), _alert("stiff_spot")
    got = [(t, c.sound) for t in (0.0, 0.5, 1.0, 3.0, 6.0)
           for c in d.update(t, (vessel, spot), (vessel, spot) if t == 0.0 else ())]
    assert got == [(0.0, "vessel"), (0.5, "stiff_spot"), (3.0, "vessel"), (6.0, "vessel")]


def test_a_notice_is_silent():
    d = CueDecider()
    notice = _alert("stiff_tissue")
    assert d.update(0.0, (notice,), (notice,)) == () and d.update(5.0, (notice,), ()) == ()


def test_sensor_lost_repeats_and_sensor_back_once():
    d = CueDecider()
    lost = _alert("sensor_lost")
    got = [c.sound for c in d.update(0.0, (lost,), (lost,))]
    got += [c.sound for c in d.update(1.0, (lost,), ())]
    got += [c.sound for c in d.update(3.0, (lost,), ())]
    got += [c.sound for c in d.update(3.5, (), (_alert("sensor_lost", False),))]
    got += [c.sound for c in d.update(4.0, (), ())]
    assert got == ["sensor_lost", "sensor_lost", "sensor_back"]


def test_bad_settings_and_arguments():
    with pytest.raises(InvalidValueError, match="pitch_low_hz"):
        CueSettings(pitch_low_hz=900.0)
    with pytest.raises(InvalidValueError, match="n_samples"):
        Synthesizer().render(-1, Tone())
    with pytest.raises(InvalidValueError, match="sample_rate_hz"):
        Synthesizer(sample_rate_hz=100)
    assert not Synthesizer().render(10, Tone(float("nan"), 0.5)).any()
