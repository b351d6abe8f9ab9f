"""``lsl:NAME``: a Lab Streaming Layer stream of frames (monitor mode).

A stream of type PVDF with Palpate's ``desc/palpate`` describes its array itself;
another program's stream is read as the device file given for it describes.
"""

from __future__ import annotations

from app.backend import Opened
from app.sources import Offer

RESOLVE_S = 1.0  # how long offers() listens for streams on the network


def open(backend, target: str, *, device_file=None) -> Opened:  # noqa: A001 - the registry's name
    from app.sources import KINDS
    from devices.lsl_source import LslSource
    files = backend.files_for(device_file)
    if backend.device_file_for(device_file) is None:
        return Opened(KINDS["lsl"], LslSource(target), f"LSL {target}", files=files)
    device = files.device_config  # another program's stream without desc/palpate: the file describes it
    return Opened(KINDS["lsl"], LslSource(target, described=device.info, layout=device.wire.layout),
                  f"LSL {target}", files=files)


def offers(backend, wait_s: float = RESOLVE_S) -> list[Offer]:
    """The streams on the network now: frames (type PVDF) and any other program's stream (read as
    a device file describes it); Palpate's own map, event and marker outlets are not frame sources."""
    try:
        import pylsl
    except ImportError:  # pragma: no cover - pylsl is a dependency
        return []
    from devices.lsl_frames import PVDF_TYPE
    found = pylsl.resolve_streams(wait_time=float(wait_s))
    out = {}
    for stream in found:
        name, kind = stream.name(), stream.type()
        if name in out or name.startswith("palpate-") and kind != PVDF_TYPE:
            continue
        how = "" if kind == PVDF_TYPE else "; read as the device file chosen for it describes it"
        out[name] = Offer(f"lsl:{name}", f"LSL {name}",
                          f"type {kind}, {stream.channel_count()} channels at {stream.nominal_srate():g} Hz "
                          f"from {stream.hostname()}{how}")
    return sorted(out.values(), key=lambda offer: offer.spec)
