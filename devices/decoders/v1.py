"""``format = "palpate-v1"`` (the default): Palpate's own wire protocol (``devices.protocol``, docs/protocol.md).

The board describes itself in HELLO packets, so its ``[wire]`` section holds only
the link's settings; the decoder is ``devices.protocol.StreamDecoder``.
"""

from __future__ import annotations

import numpy as np

from devices.decoders.base import COMMON_FIELDS, ValueLayout
from devices.decoders.cycles import V1Cycle
from devices.protocol import StreamDecoder, encode_frames, encode_hello, encode_jaw, encode_status
from devices.toml_schema import Section, Table, Text
from devices.types import DeviceInfo

NAME = "palpate-v1"
DEFAULT_BAUDRATE = 2_000_000
TABLE = Table({"format": Text(choices=(NAME,)), **COMMON_FIELDS}, closed=True, name="[wire] of a palpate-v1 board")


class V1Wire:
    """A ``[wire]`` section of ``format = "palpate-v1"``: the baud rate and the stall timeout."""

    name = NAME

    def __init__(self, section: Section, info: DeviceInfo) -> None:
        self.section = section
        self.baudrate = section["baudrate"] or DEFAULT_BAUDRATE
        self.stall_timeout_s = section["stall_timeout_s"]
        # values that reach Palpate another way (an LSL stream) are laid out as the protocol's FRAME
        self.layout = ValueLayout(info.rows, info.cols, info.films)

    def decoder(self, info: DeviceInfo) -> StreamDecoder:
        return StreamDecoder()

    def encoder(self, info: DeviceInfo) -> V1Encoder:
        return V1Encoder()


class V1Encoder:
    """Protocol v1 packets (``devices.protocol``'s encoders) for the emulator: ``frames`` one per frame."""

    sends_status = True

    @staticmethod
    def start() -> bytes:
        return b"\x00"  # a delimiter first: a receiver already listening decodes the HELLO

    @staticmethod
    def frames(counts: np.ndarray, first_seq: int, device_time_us: np.ndarray) -> list[bytes]:
        # COBS leaves no 0x00 inside a packet: the batch splits exactly at its delimiters
        return [p + b"\x00" for p in encode_frames(counts, first_seq, device_time_us).split(b"\x00")[:-1]]

    @staticmethod
    def cycle(counts: np.ndarray) -> V1Cycle:
        """The FRAMEs of a table of counts, encoded once (``devices.decoders.cycles``)."""
        return V1Cycle(counts)

    @staticmethod
    def hello(info: DeviceInfo, seq: int, device_time_us: int) -> bytes:
        return encode_hello(info, seq, device_time_us)

    @staticmethod
    def jaw(gap_um: int, seq: int, device_time_us: int) -> bytes:
        return encode_jaw(gap_um, seq, device_time_us)

    @staticmethod
    def status(code: int, text: str, seq: int, device_time_us: int) -> bytes:
        return encode_status(code, text, seq, device_time_us)


WIRE = V1Wire
