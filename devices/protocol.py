"""Wire protocol v1: the byte stream between a Palpate sensor and the host.

A stream of packets, each COBS-encoded and followed by one 0x00 delimiter.
A decoded packet is, little-endian::

    magic b"PT" | version u8 = 1 | kind u8 | seq u32 | device_time_us u64 |
    payload_len u16 | payload | crc32 u32 (zlib.crc32 of every byte before it)

Kinds: HELLO (the device describes itself; sent first and at least once a
second), FRAME (rows*cols*films int16 ADC counts, row-major [row][col][film]),
STATUS (a code and a short text), JAW (the jaw gap in micrometres, from a jaw
encoder; any rate up to the frame rate; it holds for the FRAMEs after it). ``docs/protocol.md`` is the firmware contract,
with a worked hex example produced by the encoder below.

``StreamDecoder`` turns arbitrary byte chunks into ``DeviceInfo`` /
``FrameBlock`` / ``StatusMessage`` events, resynchronising on 0x00 and never
holding more than one maximum-size encoded packet; each FrameBlock carries the
gap of the last JAW before each of its frames (``jaw_gap_mm``, NaN before one).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from cobs import cobs

from devices import device_codec
from devices.device_codec import FIELD, FLAGS, HELLO_LAYOUT
from devices.errors import PalpateError
from devices.rejects import RejectLog
from devices.types import FILMS_ALLOWED, DeviceInfo, FrameBlock, StatusMessage

MAGIC = b"PT"
VERSION = 1
KIND_HELLO = 1
KIND_FRAME = 2
KIND_STATUS = 3
KIND_JAW = 4
KINDS = {KIND_HELLO: "HELLO", KIND_FRAME: "FRAME", KIND_STATUS: "STATUS", KIND_JAW: "JAW"}

_HEADER = struct.Struct("<2sBBIQH")
_CRC = struct.Struct("<I")
HEADER_BYTES = _HEADER.size  # 18
CRC_BYTES = _CRC.size  # 4
MAX_PAYLOAD_BYTES = 16384  # a 64 x 64 x 2 frame of int16
MAX_PACKET_BYTES = HEADER_BYTES + MAX_PAYLOAD_BYTES + CRC_BYTES  # 16406 decoded
MIN_PACKET_BYTES = HEADER_BYTES + CRC_BYTES
# COBS adds one code byte per started 254-byte block; this bounds a valid encoded run.
MAX_ENCODED_BYTES = MAX_PACKET_BYTES + MAX_PACKET_BYTES // 254 + 1  # 16471
SEQ_MODULUS = 2**32

_F32 = struct.Struct("<f")
_STATUS_CODE = struct.Struct("<H")
_JAW_GAP = struct.Struct("<I")
MAX_JAW_GAP_UM = 100_000  # 100 mm: wider than any grasper opens; beyond it a JAW is corrupt
MAX_DEVICE_ID_BYTES = 64
MAX_STATUS_TEXT_BYTES = 200

STATUS_OK = 0
STATUS_OVER_RANGE = 1
STATUS_AMPLIFIER_SATURATED = 2
STATUS_LOW_SUPPLY = 3
STATUS_VENDOR_MIN = 100


class ProtocolError(PalpateError, ValueError):
    """A packet that is not valid protocol v1 (bad COBS, CRC, header or payload)."""


@dataclass(frozen=True)
class Packet:
    """One decoded, CRC-checked packet."""

    kind: int
    seq: int
    device_time_us: int
    payload: bytes | memoryview


# ---------------------------------------------------------------- encoding


def encode_packet(kind: int, seq: int, device_time_us: int, payload: bytes = b"") -> bytes:
    """COBS-encoded packet plus its 0x00 delimiter, ready to write to the wire."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    body = _HEADER.pack(MAGIC, VERSION, kind, seq % SEQ_MODULUS, device_time_us, len(payload)) + payload
    body += _CRC.pack(zlib.crc32(body))
    return cobs.encode(body) + b"\x00"


def hello_payload(info: DeviceInfo) -> bytes:
    """HELLO payload: the device's fields in ``device_codec.HELLO_LAYOUT`` order (shape, films, rate,
    ADC scale per film, pitch, device id)."""
    out = []
    for name in HELLO_LAYOUT:
        if name == FLAGS:
            out.append(b"\x00")
            continue
        kind, value = FIELD[name].hello, getattr(info, name)
        if kind == "u8":
            out.append(bytes((value,)))
        elif kind == "f32":
            out.append(_F32.pack(value))
        elif kind == "f32xfilms":
            out.append(b"".join(_F32.pack(v) for v in value))
        else:  # str8
            raw = value.encode("utf-8")
            out.append(bytes((len(raw),)) + raw)
    return b"".join(out)


def status_payload(code: int, text: str = "") -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > MAX_STATUS_TEXT_BYTES:
        raise ProtocolError(f"STATUS text of {len(raw)} bytes exceeds {MAX_STATUS_TEXT_BYTES}")
    if not 0 <= code <= 0xFFFF:
        raise ProtocolError(f"STATUS code {code} is not a u16")
    return _STATUS_CODE.pack(code) + raw


def jaw_payload(gap_um: int) -> bytes:
    """JAW payload: the jaw gap, u32 micrometres (0..MAX_JAW_GAP_UM)."""
    if not (isinstance(gap_um, int) and 0 <= gap_um <= MAX_JAW_GAP_UM):
        raise ProtocolError(f"JAW gap {gap_um!r} um is not an integer in 0..{MAX_JAW_GAP_UM}")
    return _JAW_GAP.pack(gap_um)


def encode_jaw(gap_um: int, seq: int, device_time_us: int) -> bytes:
    return encode_packet(KIND_JAW, seq, device_time_us, jaw_payload(gap_um))


def encode_hello(info: DeviceInfo, seq: int, device_time_us: int) -> bytes:
    return encode_packet(KIND_HELLO, seq, device_time_us, hello_payload(info))


def encode_status(code: int, text: str, seq: int, device_time_us: int) -> bytes:
    return encode_packet(KIND_STATUS, seq, device_time_us, status_payload(code, text))


def encode_frame(counts: np.ndarray, seq: int, device_time_us: int) -> bytes:
    """One FRAME from int16 counts shaped (rows, cols, 2)."""
    return encode_packet(KIND_FRAME, seq, device_time_us, np.asarray(counts, dtype="<i2").tobytes())


_FRAME_HEADERS = np.dtype([("magic", "S2"), ("version", "u1"), ("kind", "u1"), ("seq", "<u4"),
                           ("device_time_us", "<u8"), ("payload_len", "<u2")])


def encode_frames(counts: np.ndarray, first_seq: int, device_time_us: np.ndarray) -> bytes:
    """Consecutive FRAMEs from counts shaped (n, rows, cols, 2), seq numbers first_seq, +1, ...

    The headers and payloads of the whole batch are laid out by numpy in one
    array; each packet then costs two C calls (``zlib.crc32``, ``cobs.encode``).
    A numpy COBS and table CRC over the batch gave the same bytes but ran 60 to
    100 times slower (docs/protocol.md), so the per-packet work stays in C.
    """
    payloads = np.ascontiguousarray(counts, dtype="<i2")
    n = payloads.shape[0]
    size = payloads[0].nbytes if n else 0
    if size > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    packets = np.empty((n, HEADER_BYTES + size + CRC_BYTES), np.uint8)
    head = np.zeros(n, _FRAME_HEADERS)
    head["magic"], head["version"], head["kind"], head["payload_len"] = MAGIC, VERSION, KIND_FRAME, size
    head["seq"] = (first_seq + np.arange(n, dtype=np.int64)) % SEQ_MODULUS
    head["device_time_us"] = np.asarray(device_time_us, dtype=np.uint64)[:n]
    packets[:, :HEADER_BYTES] = head.view(np.uint8).reshape(n, HEADER_BYTES)
    packets[:, HEADER_BYTES:HEADER_BYTES + size] = payloads.reshape(n, -1).view(np.uint8)
    body = packets[:, :-CRC_BYTES]
    crcs = np.fromiter(map(zlib.crc32, body), np.uint32, n)
    packets[:, -CRC_BYTES:] = crcs.astype("<u4").view(np.uint8).reshape(n, CRC_BYTES)
    return b"\x00".join(map(cobs.encode, packets)) + b"\x00" if n else b""


# ---------------------------------------------------------------- decoding


def decode_packet(run: bytes) -> Packet:
    """Decode one COBS run (without its delimiter) and check length, CRC, magic and version."""
    kind, seq, device_time_us, payload = _decode_run(run)
    return Packet(kind, seq, device_time_us, bytes(payload))


def _decode_run(run: bytes) -> tuple[int, int, int, memoryview]:
    """``decode_packet`` without copying the payload out of the decoded body."""
    if len(run) > MAX_ENCODED_BYTES:
        raise ProtocolError(f"encoded run of {len(run)} bytes exceeds {MAX_ENCODED_BYTES}")
    try:
        body = cobs.decode(run)
    except cobs.DecodeError as exc:
        raise ProtocolError(f"bad COBS encoding: {exc}") from None
    n = len(body)
    if not MIN_PACKET_BYTES <= n <= MAX_PACKET_BYTES:
        raise ProtocolError(f"packet of {n} bytes outside {MIN_PACKET_BYTES}..{MAX_PACKET_BYTES}")
    (crc,) = _CRC.unpack_from(body, n - CRC_BYTES)
    if zlib.crc32(memoryview(body)[: n - CRC_BYTES]) != crc:
        raise ProtocolError("CRC mismatch")
    magic, version, kind, seq, device_time_us, payload_len = _HEADER.unpack_from(body)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"unsupported protocol version {version}")
    if kind not in KINDS:
        raise ProtocolError(f"unknown packet kind {kind}")
    if payload_len != n - MIN_PACKET_BYTES:
        raise ProtocolError(f"payload_len {payload_len} does not match the {n - MIN_PACKET_BYTES} bytes present")
    return kind, seq, device_time_us, memoryview(body)[HEADER_BYTES : n - CRC_BYTES]


def parse_hello(payload: bytes | memoryview) -> DeviceInfo:
    """DeviceInfo from a HELLO payload; every field range-checked before use."""
    payload = bytes(payload)
    values: dict = {}
    at = 0

    def take(n: int) -> bytes:
        nonlocal at
        if at + n > len(payload):
            raise ProtocolError(f"HELLO payload of {len(payload)} bytes is too short")
        at += n
        return payload[at - n:at]

    for name in HELLO_LAYOUT:
        kind = "u8" if name == FLAGS else FIELD[name].hello
        if kind == "u8":
            values[name] = take(1)[0]
        elif kind == "f32":
            (values[name],) = _F32.unpack(take(4))
        elif kind == "f32xfilms":
            values[name] = struct.unpack(f"<{values['films']}f", take(4 * values["films"]))
        else:  # str8
            n = take(1)[0]
            if n > MAX_DEVICE_ID_BYTES or len(payload) != at + n:
                raise ProtocolError(f"HELLO id_len {n} does not match its {len(payload) - at} bytes (max 64)")
            raw = take(n)
            try:
                values[name] = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise ProtocolError("bad HELLO: device_id is not UTF-8") from None
        if name == "cols" and not (1 <= values["rows"] <= 64 and 1 <= values["cols"] <= 64):
            raise ProtocolError(f"HELLO shape {values['rows']}x{values['cols']} outside 1..64")
        if name == "films" and values["films"] not in FILMS_ALLOWED:
            raise ProtocolError(f"HELLO channels {values['films']}, expected 1 or 2 (films per taxel)")
        if name == FLAGS and values[FLAGS] != 0:
            raise ProtocolError(f"HELLO flags {values[FLAGS]:#04x}, expected 0")
    rate = values["sample_rate_hz"]
    if not (math.isfinite(rate) and 1 <= rate <= 10000):
        raise ProtocolError(f"HELLO sample_rate_hz {rate} outside 1..10000")
    try:
        return device_codec.build(values)
    except ValueError as exc:
        raise ProtocolError(f"bad HELLO: {exc}") from None


def parse_status(payload: bytes | memoryview) -> tuple[int, str]:
    if not 2 <= len(payload) <= 2 + MAX_STATUS_TEXT_BYTES:
        raise ProtocolError(f"STATUS payload of {len(payload)} bytes outside 2..{2 + MAX_STATUS_TEXT_BYTES}")
    (code,) = _STATUS_CODE.unpack_from(payload)
    try:
        return code, bytes(payload[2:]).decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("STATUS text is not UTF-8") from None


def parse_jaw(payload: bytes | memoryview) -> int:
    """The jaw gap (um) of a JAW payload: exactly 4 bytes, at most MAX_JAW_GAP_UM."""
    if len(payload) != _JAW_GAP.size:
        raise ProtocolError(f"JAW payload of {len(payload)} bytes, expected {_JAW_GAP.size}")
    (gap_um,) = _JAW_GAP.unpack_from(payload)
    if gap_um > MAX_JAW_GAP_UM:
        raise ProtocolError(f"JAW gap {gap_um} um above {MAX_JAW_GAP_UM} um")
    return gap_um


def frame_payload_bytes(info: DeviceInfo) -> int:
    return info.rows * info.cols * info.films * 2


class StreamDecoder:
    """Incremental protocol-v1 decoder: byte chunks in, events out, in arrival order.

    ``feed(chunk, host_time_s)`` returns a list of events: a ``DeviceInfo`` when
    a HELLO describes a new device (first HELLO, or any change of its fields: a
    new stream), a ``FrameBlock`` for each run of consecutive FRAMEs of one
    device, a ``StatusMessage`` for each STATUS. A JAW sets the gap that the
    FRAMEs after it carry (``FrameBlock.jaw_gap_mm``; None for a block before
    any JAW; a new device's gap is unknown until its own JAW). Counters:

    - ``corrupt``: runs between delimiters that are not valid packets (bad COBS,
      CRC, header, oversize, or a FRAME whose size does not match the HELLO);
    - ``dropped``: packets missing from the sequence (seq gaps): lost on the link;
    - ``skipped_before_hello``: valid FRAMEs that arrived before any HELLO (the
      receiver joined a stream already running: not a loss of the link);
    - ``packets``: valid packets of any kind.

    Bytes before the first 0x00 are discarded unread (the receiver joined the
    stream mid-packet). A run longer than ``MAX_ENCODED_BYTES`` is discarded as
    corrupt without being buffered.
    """

    def __init__(self, *, synced: bool = False) -> None:
        self._pending = bytearray()
        self._synced = synced
        self._overlong = False
        self.info: DeviceInfo | None = None
        self.last_seq: int | None = None
        self.seq_modulus = SEQ_MODULUS
        self.packets = 0
        self.rejects = RejectLog()  # corrupt runs: counted, the first few kept with their byte offsets
        self.dropped = 0
        self.dropped_inferred = 0  # protocol v1 numbers its packets: no loss is inferred
        self.skipped_before_hello = 0
        self.frames = 0
        self._fed = 0  # bytes fed before the current chunk
        self._run_at = 0  # stream offset of the run being decoded
        self.jaw_gap_um: int | None = None  # the last JAW's gap (None: none since the HELLO)
        # frames of the batch being built (flushed into one FrameBlock)
        self._payloads: list[bytes] = []
        self._seqs: list[int] = []
        self._times: list[int] = []
        self._gaps: list[float] = []

    @property
    def corrupt(self) -> int:
        return self.rejects.count

    def report(self) -> dict:
        """What this decoder adds to a parse report (``SerialSource.parse_report``): nothing."""
        return {}

    @property
    def last_error(self) -> str:
        return self.rejects.last_error

    def feed(self, chunk: bytes, host_time_s: float) -> list:
        """Decode ``chunk`` (any length, any split); events stamped with ``host_time_s``."""
        events: list = []
        data = bytes(chunk)
        start = 0
        n = len(data)
        fed, self._fed = self._fed, self._fed + n
        if not self._synced:
            zero = data.find(0)
            if zero < 0:
                return events
            self._synced = True
            start = zero + 1
        while start < n:
            end = data.find(0, start)
            if not self._pending and not self._overlong:
                self._run_at = fed + start
            if end < 0:
                self._hold(data, start, n)
                break
            if self._overlong:
                self._overlong = False
                self._pending.clear()
            elif self._pending:
                if len(self._pending) + (end - start) > MAX_ENCODED_BYTES:
                    self._pending.clear()
                    self._reject("encoded run exceeds the maximum packet")
                else:
                    self._pending += data[start:end]
                    run = bytes(self._pending)
                    self._pending.clear()
                    self._run(run, host_time_s, events)
            elif end - start > MAX_ENCODED_BYTES:
                self._reject("encoded run exceeds the maximum packet")
            elif end > start:
                self._run(data[start:end], host_time_s, events)
            start = end + 1
        self._flush(host_time_s, events)
        return events

    def _hold(self, data: bytes, start: int, end: int) -> None:
        """Keep an unterminated tail, or mark it overlong once it cannot be a packet."""
        if self._overlong:
            return
        if len(self._pending) + (end - start) > MAX_ENCODED_BYTES:
            self._pending.clear()
            self._overlong = True
            self._reject("encoded run exceeds the maximum packet")
        else:
            self._pending += data[start:end]

    def _reject(self, why: str, run: bytes = b"") -> None:
        self.rejects.add(f"packet at byte {self._run_at}", why, run[:24].hex(" "))

    def _run(self, run: bytes, host_time_s: float, events: list) -> None:
        try:
            pkt = Packet(*_decode_run(run))
        except ProtocolError as exc:
            self._reject(str(exc), run)
            return
        del run
        if pkt.kind == KIND_FRAME:
            if self.info is not None and len(pkt.payload) != frame_payload_bytes(self.info):
                self._reject(
                    f"FRAME of {len(pkt.payload)} bytes, HELLO says {frame_payload_bytes(self.info)}"
                )
                return
            self._count_seq(pkt.seq)
            if self.info is None:
                self.skipped_before_hello += 1
                return
            self._payloads.append(pkt.payload)
            self._seqs.append(pkt.seq)
            self._times.append(pkt.device_time_us)
            self._gaps.append(math.nan if self.jaw_gap_um is None else self.jaw_gap_um * 1e-3)
            return
        if pkt.kind == KIND_JAW:
            try:
                gap_um = parse_jaw(pkt.payload)
            except ProtocolError as exc:
                self._reject(str(exc))
                return
            self._count_seq(pkt.seq)
            self.jaw_gap_um = gap_um
            return
        if pkt.kind == KIND_HELLO:
            try:
                info = parse_hello(pkt.payload)
            except ProtocolError as exc:
                self._reject(str(exc))
                return
            self._count_seq(pkt.seq)
            if info != self.info:
                self._flush(host_time_s, events)
                self.info = info
                self.jaw_gap_um = None  # a new device: its gap is unknown until its own JAW
                events.append(info)
            return
        try:
            code, text = parse_status(pkt.payload)
        except ProtocolError as exc:
            self._reject(str(exc))
            return
        self._count_seq(pkt.seq)
        self._flush(host_time_s, events)
        events.append(StatusMessage(code, text, pkt.device_time_us, host_time_s))

    def _count_seq(self, seq: int) -> None:
        """Count a seq gap as dropped packets; a backwards jump is a device restart, not a loss."""
        self.packets += 1
        if self.last_seq is not None:
            gap = (seq - self.last_seq - 1) % SEQ_MODULUS
            if gap < SEQ_MODULUS // 2:
                self.dropped += gap
        self.last_seq = seq

    def _flush(self, host_time_s: float, events: list) -> None:
        if not self._payloads:
            return
        info = self.info
        assert info is not None
        n = len(self._payloads)
        counts = np.frombuffer(b"".join(self._payloads), dtype="<i2").astype(np.int16, copy=False)
        gaps = np.array(self._gaps, dtype=np.float64)
        block = FrameBlock(
            info,
            counts.reshape(n, info.rows, info.cols, info.films),
            np.array(self._seqs, dtype=np.uint32),
            np.array(self._times, dtype=np.uint64),
            np.full(n, host_time_s, dtype=np.float64),
            None if np.isnan(gaps).all() else gaps,
        )
        self.frames += n
        self._payloads.clear()
        self._seqs.clear()
        self._times.clear()
        self._gaps.clear()
        events.append(block)
