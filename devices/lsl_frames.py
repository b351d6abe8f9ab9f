"""Raw sensor frames on Lab Streaming Layer: the ``PVDF`` stream contract (docs/lsl.md).

One LSL sample is one frame: int16, ``rows * cols * films`` channels in the wire
protocol's order ``[row][col][film]`` (channel 0 the rigid-element film,
channel 1 the total-force film; a force-only sensor's one film), optionally
followed by two jaw-gap channels (``desc/palpate/jaw_gap_channels`` = 2): the
gap's whole millimetres, then its remaining micrometres (0-999), both -1 while
no gap is known, so the wire protocol's JAW resolution (1 um, up to 100 mm)
travels exactly in int16. The stream's ``desc/palpate`` element says what the
array is (``devices.device_codec``'s text form, and ``measures``: "force and
stiffness" or "force only"). ``palpate stream --raw`` publishes such a stream and
``LslSource`` (``lsl:NAME``) reads one, from Palpate or from any other program.
pylsl is imported by the callers that need it, so nothing else pays for it.
"""

from __future__ import annotations

import math

import numpy as np

from devices import device_codec
from devices.errors import DeviceError, InvalidValueError
from devices.types import DeviceInfo

PVDF_TYPE = "PVDF"
PVDF_FORMAT = "int16"
DESC_ELEMENT = "palpate"
JAW_FIELD = "jaw_gap_channels"
JAW_CHANNELS = (("jaw_gap_mm", "mm"), ("jaw_gap_um", "um"))  # whole mm, then the um beyond them
NO_JAW_GAP = -1
MAX_JAW_GAP_UM = 100_000  # the wire protocol's JAW range (docs/protocol.md)


def channel_count(info: DeviceInfo) -> int:
    return info.rows * info.cols * info.films


def device_desc(info: DeviceInfo) -> dict[str, str]:
    """The ``desc/palpate`` fields of a device, as text (``devices.device_codec``: exact round trip)."""
    return device_codec.to_text(info)


def frames_stream_info(pylsl, info: DeviceInfo, name: str, source_id: str, *, jaw: bool = True):
    """A ``pylsl.StreamInfo`` for raw frames of ``info``, with ``desc/palpate`` and channel labels
    (and, with ``jaw``, the two jaw-gap channels after the films')."""
    extra = len(JAW_CHANNELS) if jaw else 0
    stream = pylsl.StreamInfo(name, PVDF_TYPE, channel_count(info) + extra, float(info.sample_rate_hz),
                              PVDF_FORMAT, source_id)
    desc = stream.desc()
    element = desc.append_child(DESC_ELEMENT)
    for key, value in device_desc(info).items():
        element.append_child_value(key, value)
    if jaw:
        element.append_child_value(JAW_FIELD, str(extra))
    element.append_child_value("measures", "force only" if info.force_only else "force and stiffness")
    channels = desc.append_child("channels")
    for r in range(info.rows):
        for c in range(info.cols):
            for film in info.film_names:
                ch = channels.append_child("channel")
                ch.append_child_value("label", f"r{r}c{c}_{film}")
                ch.append_child_value("unit", "counts")
                ch.append_child_value("type", f"{film} film")
    for label, unit in JAW_CHANNELS[:extra]:
        ch = channels.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", "jaw gap")
    return stream


def jaw_samples(gaps_mm: np.ndarray | None, n: int) -> np.ndarray:
    """The two jaw-gap channels of ``n`` frames, int16 ``(n, 2)``: whole mm and the um beyond them,
    -1 where no gap is known (NaN, or a block without gaps)."""
    out = np.full((n, 2), NO_JAW_GAP, dtype=np.int16)
    if gaps_mm is None:
        return out
    gaps = np.asarray(gaps_mm, dtype=np.float64)
    ok = np.isfinite(gaps)
    um = np.clip(np.round(np.where(ok, gaps, 0.0) * 1000.0), 0, MAX_JAW_GAP_UM).astype(np.int64)
    out[ok, 0] = um[ok] // 1000
    out[ok, 1] = um[ok] % 1000
    return out


def jaw_gaps_mm(samples: np.ndarray) -> np.ndarray | None:
    """The jaw gap (mm, NaN where unknown) of frames' two jaw-gap channels; None if none is known."""
    mm = samples[:, 0].astype(np.int64)
    um = samples[:, 1].astype(np.int64)
    ok = (mm >= 0) & (um >= 0) & (um < 1000)
    if not ok.any():
        return None
    return np.where(ok, mm + um / 1000.0, np.nan)


def jaw_channel_count(stream) -> int:
    """How many jaw-gap channels a PVDF stream says it carries after the films' (0 or 2)."""
    child = stream.desc().child(DESC_ELEMENT).child(JAW_FIELD)
    if child.empty():
        return 0
    text = child.child_value().strip()
    if text != str(len(JAW_CHANNELS)):
        raise DeviceError(f"LSL stream {stream.name()!r}: desc/{DESC_ELEMENT}/{JAW_FIELD} = {text!r}, "
                          f"expected {len(JAW_CHANNELS)} (or absent)")
    return len(JAW_CHANNELS)


def device_from_stream_info(stream, described: DeviceInfo | None = None) -> DeviceInfo:
    """The ``DeviceInfo`` a PVDF stream describes (its full info, from ``inlet.info()``).

    Refuses, with one line naming the stream, a stream of another type, one
    without a complete ``desc/palpate``, or one whose channel count, channel
    format or nominal rate does not match its description. ``described`` (a
    device file's) stands in for a stream of another program that has no
    ``desc/palpate``: the stream must then match it (channels, rate).
    """
    import pylsl

    name = stream.name()
    where = f"LSL stream {name!r}"
    if stream.type() != PVDF_TYPE and described is None:
        raise DeviceError(f"{where}: type {stream.type()!r}, expected {PVDF_TYPE!r} "
                          "(or give its device file: --device-file)")
    element = stream.desc().child(DESC_ELEMENT)
    if element.empty() and described is None:
        raise DeviceError(f"{where}: no desc/{DESC_ELEMENT} element describing the array "
                          f"({', '.join(device_codec.text_keys(2))}); give its device file "
                          "(--device-file) to read a stream of another program")
    if described is not None:
        info, of = described, "the device file"
    else:
        def get(key: str) -> str | None:
            child = element.child(key)
            return None if child.empty() else child.child_value()

        try:
            info = device_codec.from_text(get, prefix=f"desc/{DESC_ELEMENT}/")
        except InvalidValueError as exc:
            raise DeviceError(f"{where}: {exc}") from None
        of = f"desc/{DESC_ELEMENT}"
    jaw = jaw_channel_count(stream) if described is None else 0
    expected = channel_count(info) + jaw
    if stream.channel_count() != expected:
        with_jaw = f" + {jaw} jaw-gap channels" if jaw else ""
        raise DeviceError(f"{where}: {stream.channel_count()} channels, but {of} "
                          f"describes {info.rows}x{info.cols}x{info.films}{with_jaw} = {expected}")
    formats = {getattr(pylsl, f"cf_{f}"): f for f in
               ("float32", "double64", "string", "int32", "int16", "int8", "int64")}
    fmt = formats.get(stream.channel_format(), str(stream.channel_format()))
    if described is None and stream.channel_format() != pylsl.cf_int16:
        raise DeviceError(f"{where}: channel format {fmt}, expected {PVDF_FORMAT} ADC counts")
    if described is not None and fmt == "string":
        raise DeviceError(f"{where}: channel format string, expected numbers")
    rate = stream.nominal_srate()
    if not math.isclose(rate, info.sample_rate_hz, rel_tol=1e-6):
        rate_key = "the device file's sample_rate_hz" if described is not None else f"{of}/sample_rate_hz"
        raise DeviceError(f"{where}: nominal rate {rate:g} Hz, but {rate_key} is {info.sample_rate_hz:g} Hz")
    return info
