"""Raw sensor frames on Lab Streaming Layer: the ``PVDF`` stream contract (docs/lsl.md).

One LSL sample is one frame: int16, ``rows * cols * 2`` channels in the wire
protocol's order ``[row][col][channel]`` (channel 0 the rigid-element film,
channel 1 the total-force film), optionally followed by two jaw-gap channels
(``desc/palpate/jaw_gap_channels`` = 2): the gap's whole millimetres, then its
remaining micrometres (0-999), both -1 while no gap is known, so the wire
protocol's JAW resolution (1 um, up to 100 mm) travels exactly in int16. The
stream's ``desc/palpate`` element says what the array is. ``palpate stream --raw`` publishes such a stream and
``LslSource`` (``lsl:NAME``) reads one, from Palpate or from any other program.
pylsl is imported by the callers that need it, so nothing else pays for it.
"""

from __future__ import annotations

import math

import numpy as np

from devices.errors import DeviceError, InvalidValueError
from devices.types import CHANNELS, DeviceInfo

PVDF_TYPE = "PVDF"
PVDF_FORMAT = "int16"
DESC_ELEMENT = "palpate"
DESC_FIELDS = ("rows", "cols", "pitch_mm", "volts_per_count_rigid", "volts_per_count_total",
               "device_id", "sample_rate_hz")
FILM_NAMES = ("rigid", "total")
JAW_FIELD = "jaw_gap_channels"
JAW_CHANNELS = (("jaw_gap_mm", "mm"), ("jaw_gap_um", "um"))  # whole mm, then the um beyond them
NO_JAW_GAP = -1
MAX_JAW_GAP_UM = 100_000  # the wire protocol's JAW range (docs/protocol.md)


def channel_count(info: DeviceInfo) -> int:
    return info.rows * info.cols * CHANNELS


def device_desc(info: DeviceInfo) -> dict[str, str]:
    """The ``desc/palpate`` fields of a device, as text (floats as ``repr``: exact round trip)."""
    return {
        "rows": str(info.rows),
        "cols": str(info.cols),
        "pitch_mm": repr(float(info.pitch_mm)),
        "volts_per_count_rigid": repr(float(info.volts_per_count[0])),
        "volts_per_count_total": repr(float(info.volts_per_count[1])),
        "device_id": info.device_id,
        "sample_rate_hz": repr(float(info.sample_rate_hz)),
    }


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
    channels = desc.append_child("channels")
    for r in range(info.rows):
        for c in range(info.cols):
            for film in FILM_NAMES:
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


def device_from_stream_info(stream) -> DeviceInfo:
    """The ``DeviceInfo`` a PVDF stream describes (its full info, from ``inlet.info()``).

    Refuses, with one line naming the stream, a stream of another type, one
    without a complete ``desc/palpate``, or one whose channel count, channel
    format or nominal rate does not match its description.
    """
    import pylsl

    name = stream.name()
    where = f"LSL stream {name!r}"
    if stream.type() != PVDF_TYPE:
        raise DeviceError(f"{where}: type {stream.type()!r}, expected {PVDF_TYPE!r}")
    element = stream.desc().child(DESC_ELEMENT)
    if element.empty():
        raise DeviceError(f"{where}: no desc/{DESC_ELEMENT} element describing the array "
                          f"({', '.join(DESC_FIELDS)})")
    text = {}
    for key in DESC_FIELDS:
        child = element.child(key)
        if child.empty():
            raise DeviceError(f"{where}: desc/{DESC_ELEMENT}/{key} is missing")
        text[key] = child.child_value()

    def number(key: str, kind=float):
        try:
            value = kind(text[key].strip())
        except ValueError:
            raise DeviceError(f"{where}: desc/{DESC_ELEMENT}/{key} = {text[key]!r} is not "
                              f"{'a whole number' if kind is int else 'a number'}") from None
        if kind is float and not math.isfinite(value):
            raise DeviceError(f"{where}: desc/{DESC_ELEMENT}/{key} = {text[key]!r} is not finite")
        return value

    try:
        info = DeviceInfo(
            rows=number("rows", int), cols=number("cols", int),
            sample_rate_hz=number("sample_rate_hz"),
            volts_per_count=(number("volts_per_count_rigid"), number("volts_per_count_total")),
            pitch_mm=number("pitch_mm"), device_id=text["device_id"].strip())
    except InvalidValueError as exc:
        raise DeviceError(f"{where}: desc/{DESC_ELEMENT}: {exc}") from None
    jaw = jaw_channel_count(stream)
    expected = channel_count(info) + jaw
    if stream.channel_count() != expected:
        with_jaw = f" + {jaw} jaw-gap channels" if jaw else ""
        raise DeviceError(f"{where}: {stream.channel_count()} channels, but desc/{DESC_ELEMENT} "
                          f"describes {info.rows}x{info.cols}x{CHANNELS}{with_jaw} = {expected}")
    if stream.channel_format() != pylsl.cf_int16:
        formats = {getattr(pylsl, f"cf_{f}"): f for f in
                   ("float32", "double64", "string", "int32", "int16", "int8", "int64")}
        fmt = formats.get(stream.channel_format(), str(stream.channel_format()))
        raise DeviceError(f"{where}: channel format {fmt}, expected {PVDF_FORMAT} ADC counts")
    rate = stream.nominal_srate()
    if not math.isclose(rate, info.sample_rate_hz, rel_tol=1e-6):
        raise DeviceError(f"{where}: nominal rate {rate:g} Hz, but desc/{DESC_ELEMENT}/sample_rate_hz "
                          f"is {info.sample_rate_hz:g} Hz")
    return info
