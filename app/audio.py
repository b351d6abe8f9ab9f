"""Audio out: the pipeline's cue stream, rendered to PCM by the feedback layer, played by QtMultimedia.

Push mode: each GUI tick writes what the synthesiser produced for the elapsed
time into a ``QAudioSink``'s device, no more than the sink has room for. With no
audio device (or a sink that fails to open) ``available`` is False and
``message`` says why; the window shows it and everything else carries on.
``stateChanged`` is polled, never connected (HEADLESS.md: PySide6 6.12 raises).
The sink's errors are compared by name: PySide6 6.12 returns ``QtAudio.Error``,
which is not equal to the same member of ``QAudio.Error`` (the window was mute
with a working device: "failed to open (NoError)").
"""

from __future__ import annotations

import numpy as np

SAMPLE_RATE_HZ = 48_000


def _error_name(sink) -> str:
    """The sink's error as its name ("NoError", "OpenError", ...), whichever enum class carries it."""
    return sink.error().name


class AudioOutput:
    """A mono int16 48 kHz push sink with mute and volume (0..1)."""

    def __init__(self, sample_rate_hz: int = SAMPLE_RATE_HZ) -> None:
        self.sample_rate_hz = sample_rate_hz
        self.volume = 0.6
        self.muted = False
        self.available = False
        self.message = "audio: not started"
        self.samples_written = 0
        self.cues_played = 0
        self._sink = None
        self._device = None

    def start(self) -> None:
        try:
            from PySide6.QtMultimedia import QAudioFormat, QAudioSink, QMediaDevices
        except ImportError as exc:
            self.message = f"audio off: QtMultimedia unavailable ({exc})"
            return
        outputs = QMediaDevices.audioOutputs()
        if not outputs:
            self.message = "audio off: no audio output device"
            return
        dev = QMediaDevices.defaultAudioOutput()
        if dev.isNull():
            dev = outputs[0]
        fmt = QAudioFormat()
        fmt.setSampleRate(self.sample_rate_hz)
        fmt.setChannelCount(1)
        fmt.setSampleFormat(QAudioFormat.SampleFormat.Int16)
        if not dev.isFormatSupported(fmt):
            self.message = f"audio off: {dev.description()} does not play 48 kHz mono 16-bit"
            return
        self._sink = QAudioSink(dev, fmt)
        self._sink.setBufferSize(self.sample_rate_hz // 5 * 2)  # 200 ms
        self._sink.setVolume(0.0 if self.muted else self.volume)
        self._device = self._sink.start()
        error = _error_name(self._sink)
        if self._device is None or error != "NoError":
            self.message = f"audio off: {dev.description()} failed to open ({error})"
            self._sink.stop()
            self._sink = None
            self._device = None
            return
        self.available = True
        self.message = f"audio: {dev.description()}"

    def poll(self) -> None:
        """Notice a sink that failed after starting (device gone)."""
        if self._sink is None:
            return
        error = _error_name(self._sink)
        if error not in ("NoError", "UnderrunError"):
            self.available = False
            self.message = f"audio off: output failed ({error})"
            self._sink.stop()
            self._sink = None
            self._device = None

    @property
    def bytes_free(self) -> int:
        return int(self._sink.bytesFree()) if self._sink is not None else 0

    def write(self, pcm: np.ndarray) -> int:
        """Queue int16 (or float -1..1) mono samples; returns how many were taken."""
        if not self.available or self._device is None:
            return 0
        pcm = np.asarray(pcm)
        if pcm.dtype != np.int16:
            pcm = np.round(np.clip(pcm, -1.0, 1.0) * 32767).astype(np.int16)
        room = self.bytes_free // 2
        take = pcm[:room]
        if take.size:
            self._device.write(take.tobytes())
            self.samples_written += int(take.size)
        return int(take.size)

    def set_volume(self, volume: float) -> None:
        if not 0.0 <= volume <= 1.0:
            raise ValueError(f"volume must be in 0..1, got {volume!r}")
        self.volume = float(volume)
        if self._sink is not None:
            self._sink.setVolume(0.0 if self.muted else self.volume)

    def set_muted(self, muted: bool) -> None:
        self.muted = bool(muted)
        if self._sink is not None:
            self._sink.setVolume(0.0 if self.muted else self.volume)

    def status(self) -> str:
        if not self.available:
            return self.message
        return f"{self.message} ({'muted' if self.muted else f'volume {self.volume:.0%}'})"

    def stop(self) -> None:
        if self._sink is not None:
            self._sink.stop()
            self._sink = None
            self._device = None
        self.available = False
