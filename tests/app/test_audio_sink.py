"""What the window plays, as heard on a real pulseaudio sink: its monitor recorded with ``parec``.

``bash .ci/test`` starts a null sink and sets ``PULSE_SERVER`` (HEADLESS.md);
with it the window's audio must open, and every check here is on the recorded
sound, so a mute window (a sink that never opened, cues never written) fails.
Without ``PULSE_SERVER`` these tests are skipped with that reason; the window
with no audio device at all is ``test_no_audio_device_says_so_and_runs``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import time

import numpy as np
import pytest

from app.backend import Backend

pytestmark = pytest.mark.skipif(
    not os.environ.get("PULSE_SERVER") or shutil.which("parec") is None,
    reason="needs the test command's pulseaudio null sink and parec (bash .ci/test)")

RATE_HZ = 48_000
FRAME_S = 0.02  # cue analysis: shorter than the 40 ms between two notes of a cue
HOP_S = 0.01
TONE_FRAME_S = 0.25  # the tone's pitch: 4 Hz bins, interpolated by zero padding

# the documented sounds (docs/pipeline.md, "Audio cues")
STIFF_SPOT_HZ = (1320.0, 1760.0)
VESSEL_HZ = 1100.0
OVERFORCE_HZ = 660.0


def documented_pitch_hz(modulus_kpa: float) -> float:
    """docs/pipeline.md: 5 kPa -> 220 Hz, 500 kPa -> 880 Hz, linear in octaves of log modulus."""
    u = min(max(math.log10(modulus_kpa / 5.0) / 2.0, 0.0), 1.0)
    return 220.0 * 4.0 ** u


def phantom(tmp_path, name: str, disc_kpa: float) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\nthickness_mm = 3.0\nsize_mm = [40.0, 20.0]\nmodulus_kpa = 6.0\n'
                    f'[[inclusions]]\nshape = "disc"\ncenter_mm = [20.0, 10.0]\nradius_mm = 3.0\n'
                    f'modulus_kpa = {disc_kpa}\n')
    return f"sim:{path}"


class Monitor:
    """``parec`` of the null sink's monitor, 48 kHz mono int16, while the Qt loop runs."""

    def __init__(self, tmp_path, qtbot) -> None:
        self.qtbot = qtbot
        self.path = tmp_path / "monitor.raw"
        sources = subprocess.run(["pactl", "list", "short", "sources"], capture_output=True, text=True,
                                 timeout=10).stdout
        monitors = [line.split("\t")[1] for line in sources.splitlines() if ".monitor" in line]
        assert monitors, f"the test command's null sink has no monitor: {sources!r}"
        self.device = monitors[0]

    def record(self, seconds: float, during=None) -> np.ndarray:
        """``seconds`` of the sink, counted in samples (parec may take a second to start under load),
        calling ``during()`` every 10 ms while it records; int16 samples as float."""
        want_bytes = 2 * int(seconds * RATE_HZ)
        with open(self.path, "wb") as out:
            proc = subprocess.Popen(["parec", "-d", self.device, "--raw", "--format=s16le",
                                     f"--rate={RATE_HZ}", "--channels=1", "--latency-msec=50"], stdout=out)
            try:
                deadline = time.monotonic() + seconds + 30
                while self.path.stat().st_size < want_bytes:
                    assert proc.poll() is None and time.monotonic() < deadline, "parec stopped recording"
                    self.qtbot.wait(10)
                    if during is not None:
                        during()
            finally:
                proc.terminate()
                proc.wait(timeout=10)
        return np.fromfile(self.path, dtype="<i2", count=want_bytes // 2).astype(float)


def spectra(x: np.ndarray, frame_s: float = FRAME_S,
            hop_s: float = HOP_S) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Hann frames: (start times s, frequencies Hz, magnitudes (frames, freqs), RMS per frame)."""
    n, hop = int(frame_s * RATE_HZ), int(hop_s * RATE_HZ)
    starts = np.arange(0, max(x.size - n, 0), hop)
    frames = np.stack([x[s:s + n] for s in starts])
    mags = np.abs(np.fft.rfft(frames * np.hanning(n), 8 * n, axis=1))
    return starts / RATE_HZ, np.fft.rfftfreq(8 * n, 1.0 / RATE_HZ), mags, np.sqrt(np.mean(frames ** 2, axis=1))


def times_playing(x: np.ndarray, pitch_hz: float, share: float = 0.3) -> np.ndarray:
    """Start times of the frames whose spectrum near ``pitch_hz`` is at least ``share`` of its peak."""
    t, f, mags, rms = spectra(x)
    near = np.abs(f - pitch_hz) <= 15.0
    on = (mags[:, near].max(axis=1) >= share * mags.max(axis=1)) & (rms > 100.0)
    return t[on]


def tone_pitches_hz(x: np.ndarray) -> np.ndarray:
    """The loudest frequency of the tone's 200-900 Hz band in each 0.25 s of the recording
    that sounds (the cues lie outside the band)."""
    _, f, mags, rms = spectra(x, TONE_FRAME_S, TONE_FRAME_S)
    band = (f >= 200.0) & (f <= 900.0)
    return f[band][np.argmax(mags[:, band], axis=1)][rms > 100.0]


def onsets(times: np.ndarray) -> np.ndarray:
    """The first frame of each run of frames in a row (a note's start)."""
    return times[np.r_[True, np.diff(times) > 1.5 * HOP_S]] if times.size else times


@pytest.fixture
def sink_window(make_window, tmp_path, qtbot):
    def make(source):
        w = make_window(Backend(record_dir=tmp_path), source=source, audio=True)
        assert w.audio.available, f"the test command's sink exists but audio did not open: {w.audio.message}"
        assert w.audio_label.text().startswith("audio: "), w.audio_label.text()
        return w
    return make


def test_the_window_writes_to_the_sink_and_its_controls_reach_it(sink_window, qtbot):
    w = sink_window("sim:liver-with-tumour")
    qtbot.waitUntil(lambda: w.audio.samples_written > 4800, timeout=5000)
    w.settings_form.widgets["muted"].setChecked(True)
    qtbot.waitUntil(lambda: "muted" in w.audio_label.text(), timeout=2000)
    assert w.audio.muted and w.audio._sink.volume() == 0.0
    w.settings_form.widgets["muted"].setChecked(False)
    w.settings_form.widgets["volume"].setValue(20)
    assert w.audio.volume == 0.2 and w.audio._sink.volume() == pytest.approx(0.2)
    assert "audio off" not in w.status.text()  # the status line says why audio is off only when it is


def stiffest_reading_kpa(w) -> float:
    from feedback.types import Flag
    m = w.session.latest
    usable = m.contact & (m.flag == Flag.OK) & np.isfinite(m.modulus_kpa)
    return float(np.max(m.modulus_kpa[usable])) if usable.any() else math.nan


def test_window_plays_the_stiff_spot_cue_and_the_tone_of_the_map_on_the_sink(sink_window, tmp_path, qtbot):
    """A 30 kPa disc in 6 kPa under the jaw: the stiff-spot cue (1320 then 1760 Hz) sounds,
    the tone sits at the documented pitch of the map's stiffest reading, and a stiffer disc
    raises it; muted, the sink is silent."""
    monitor = Monitor(tmp_path, qtbot)
    pitches = {}
    # (a 200 kPa disc would take the whole grasp: the 6 kPa round it too lightly loaded to read, no
    # surroundings for a stiff spot, and the alert is stiff tissue)
    for disc_kpa in (30.0, 90.0):
        w = sink_window(phantom(tmp_path, f"disc-{disc_kpa:g}", disc_kpa))
        played = []  # the tone of each map shown while recording

        def sample(w=w, played=played):
            m = w.session.latest
            if m is not None and w.session.live and m.tone.gain > 0:
                assert m.tone.pitch_hz == pytest.approx(documented_pitch_hz(stiffest_reading_kpa(w)), rel=1e-9)
                played.append(m.tone.pitch_hz)

        x = monitor.record(5.0, sample)
        rms = float(np.sqrt(np.mean(x ** 2)))
        assert rms > 500, f"the sink's monitor is (nearly) silent: RMS {rms:.0f} of int16"
        assert "stiff_spot" in [a.kind for a in w.session.alert_log]
        low, high = (onsets(times_playing(x, f)) for f in STIFF_SPOT_HZ)
        assert low.size >= 1, "the stiff-spot cue's 1320 Hz note never sounded"
        assert any(np.any((high - t > 0.05) & (high - t < 0.17)) for t in low), \
            f"no 1760 Hz note 0.1 s after a 1320 Hz one: 1320 at {low}, 1760 at {high}"
        heard = tone_pitches_hz(x)
        played = np.asarray(played)
        assert heard.size >= 10 and played.size >= 10, (heard.size, played.size)
        # nearly every 0.25 s heard is a pitch the maps asked for, to the FFT's resolution (4 Hz);
        # a quarter second may hold a grasp's start (the tone fading in under the cue)
        off = np.min(np.abs(heard[:, None] - played[None, :]), axis=1)
        assert np.mean(off < 6.0) >= 0.8, f"heard {heard} Hz; the maps asked for {np.unique(np.round(played))}"
        assert np.median(heard) == pytest.approx(np.median(played), rel=0.03)
        pitches[disc_kpa] = float(np.median(heard))
        if disc_kpa == 30.0:
            w.settings_form.widgets["muted"].setChecked(True)
            qtbot.wait(400)  # what the sink already holds (200 ms) plays out
            quiet = monitor.record(1.0)
            assert float(np.sqrt(np.mean(quiet ** 2))) < 20, "muted, the window still sounds"
            w.settings_form.widgets["muted"].setChecked(False)  # a saved setting: the next window's too
        w.close()
    assert pitches[90.0] > pitches[30.0] * 1.25, pitches


def test_window_plays_the_vessel_and_overforce_cues_on_the_sink(sink_window, tmp_path, qtbot):
    """The pulsing artery: the vessel cue, 1100 Hz beeps in pairs 0.15 s apart. Then the
    overforce limit set below the grasp: the overforce cue, 660 Hz beeps 0.12 s apart."""
    monitor = Monitor(tmp_path, qtbot)
    w = sink_window("sim:artery-under-fat")
    x = monitor.record(6.0)
    assert "vessel" in w.cues_heard, w.cues_heard
    beeps = onsets(times_playing(x, VESSEL_HZ))
    assert beeps.size >= 2, f"the vessel cue's 1100 Hz never sounded twice: {beeps}"
    assert np.any(np.abs(np.diff(beeps) - 0.15) < 0.04), f"no heartbeat pair 0.15 s apart: {beeps}"
    w.parameters.set("overforce_threshold_n", 2.0)
    x = monitor.record(4.0)
    assert "overforce" in w.cues_heard, w.cues_heard
    beeps = onsets(times_playing(x, OVERFORCE_HZ))
    assert beeps.size >= 3, f"the overforce cue's 660 Hz beeps: {beeps}"
    assert np.any(np.abs(np.diff(beeps) - 0.12) < 0.04), f"no beeps 0.12 s apart: {beeps}"
