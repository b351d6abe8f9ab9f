"""The data a sensor delivers and the contract every frame source keeps.

``DeviceInfo`` describes an array; ``FrameBlock`` carries n consecutive frames as
one read-only ``(n, rows, cols, films)`` int16 array of ADC counts: with two films
per taxel channel 0 is the rigid-element film and channel 1 the total-force film;
a force-only sensor (one film per taxel, e.g. a pressure array) has channel 0
only, its force film. ``FrameSource`` is what the serial source, the emulator
client, the simulator and replay all implement.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from devices.errors import InvalidValueError

RIGID_CHANNEL = 0
TOTAL_CHANNEL = 1
CHANNELS = 2  # films per taxel of the paper's sensor
FILMS_ALLOWED = (1, 2)
FILM_NAMES = {2: ("rigid", "total"), 1: ("force",)}  # each film's name, in channel order


@dataclass(frozen=True)
class DeviceInfo:
    """What a sensor array is: shape, films per taxel, rate, ADC scale and geometry.

    ``films`` is 2 for the paper's sensor (rigid-element and total-force film) or
    1 for a force-only sensor; ``volts_per_count`` has one number per film.
    Every place a device description travels (HELLO, a log's metadata, an LSL
    stream's desc, JSON) writes and reads it through ``devices.device_codec``.
    """

    rows: int
    cols: int
    sample_rate_hz: float
    volts_per_count: tuple[float, ...]
    pitch_mm: float
    device_id: str = ""
    films: int = CHANNELS

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, int) and 1 <= self.rows <= 64):
            raise InvalidValueError(f"rows must be an integer in 1..64, got {self.rows!r}")
        if not (isinstance(self.cols, int) and 1 <= self.cols <= 64):
            raise InvalidValueError(f"cols must be an integer in 1..64, got {self.cols!r}")
        if isinstance(self.films, bool) or self.films not in FILMS_ALLOWED:
            raise InvalidValueError(f"films must be 1 or 2 per taxel, got {self.films!r}")
        if not (math.isfinite(self.sample_rate_hz) and 1 <= self.sample_rate_hz <= 10000):
            raise InvalidValueError(
                f"sample_rate_hz must be in 1..10000, got {self.sample_rate_hz!r}"
            )
        vpc = tuple(float(v) for v in self.volts_per_count)
        if len(vpc) != self.films or not all(math.isfinite(v) and v > 0 for v in vpc):
            raise InvalidValueError(
                f"volts_per_count must be {self.films} positive number{'s' if self.films > 1 else ''} "
                f"(one per film), got {self.volts_per_count!r}"
            )
        object.__setattr__(self, "volts_per_count", vpc)
        if not (math.isfinite(self.pitch_mm) and self.pitch_mm > 0):
            raise InvalidValueError(f"pitch_mm must be positive, got {self.pitch_mm!r}")
        if len(self.device_id.encode("utf-8")) > 64:
            raise InvalidValueError("device_id must be at most 64 bytes of UTF-8")

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape of one frame: (rows, cols, films)."""
        return (self.rows, self.cols, self.films)

    @property
    def taxels(self) -> int:
        return self.rows * self.cols

    @property
    def force_only(self) -> bool:
        """One film per taxel: the sensor measures force, not stiffness (no force ratio, no modulus)."""
        return self.films == 1

    @property
    def film_names(self) -> tuple[str, ...]:
        """Each film's name in channel order: ("rigid", "total"), or ("force",) for a force-only sensor."""
        return FILM_NAMES[self.films]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def _concatenate_optional(parts: list[np.ndarray | None], blocks: list) -> np.ndarray | None:
    """An optional per-frame field of consecutive blocks: None if none has it, NaN where one lacks it."""
    if all(p is None for p in parts):
        return None
    return np.concatenate([p if p is not None else np.full(len(b), np.nan) for p, b in zip(parts, blocks, strict=True)])


@dataclass(frozen=True)
class FrameBlock:
    """n consecutive frames of one device, read-only.

    ``counts``: int16 ``(n, rows, cols, films)`` ADC counts.
    ``seq``: uint32 ``(n,)`` packet sequence numbers (wrap at 2**32).
    ``device_time_us``: uint64 ``(n,)`` device timestamps.
    ``host_time_s``: float64 ``(n,)`` host arrival times (``time.monotonic()``).
    ``jaw_gap_mm``: float64 ``(n,)`` the jaw gap at each frame (the last JAW
    packet's, mm; NaN before the first), or None from a device that reports none.
    ``lsl_time_s``: float64 ``(n,)`` each frame's Lab Streaming Layer time stamp on
    the receiving host's LSL clock (``pylsl.local_clock()``), or None from a source
    that is not an LSL stream.
    """

    info: DeviceInfo
    counts: np.ndarray
    seq: np.ndarray
    device_time_us: np.ndarray
    host_time_s: np.ndarray
    jaw_gap_mm: np.ndarray | None = None
    lsl_time_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        counts = np.asarray(self.counts)
        if counts.dtype != np.int16:
            raise InvalidValueError(f"FrameBlock counts must be int16, got {counts.dtype}")
        if counts.ndim != 4 or counts.shape[1:] != self.info.shape:
            raise InvalidValueError(
                f"FrameBlock counts shape {counts.shape} does not match device "
                f"(n, {self.info.rows}, {self.info.cols}, {self.info.films})"
            )
        n = counts.shape[0]
        seq = np.asarray(self.seq, dtype=np.uint32)
        dev = np.asarray(self.device_time_us, dtype=np.uint64)
        host = np.asarray(self.host_time_s, dtype=np.float64)
        for name, arr in (("seq", seq), ("device_time_us", dev), ("host_time_s", host)):
            if arr.shape != (n,):
                raise InvalidValueError(f"FrameBlock {name} must have shape ({n},), got {arr.shape}")
        object.__setattr__(self, "counts", _readonly(counts))
        object.__setattr__(self, "seq", _readonly(seq))
        object.__setattr__(self, "device_time_us", _readonly(dev))
        object.__setattr__(self, "host_time_s", _readonly(host))
        for name in ("jaw_gap_mm", "lsl_time_s"):
            if getattr(self, name) is not None:
                arr = np.asarray(getattr(self, name), dtype=np.float64)
                if arr.shape != (n,):
                    raise InvalidValueError(f"FrameBlock {name} must have shape ({n},), got {arr.shape}")
                object.__setattr__(self, name, _readonly(arr))

    def __len__(self) -> int:
        return int(self.counts.shape[0])

    @property
    def volts(self) -> np.ndarray:
        """Film voltages, float64 ``(n, rows, cols, films)``."""
        return self.counts * np.asarray(self.info.volts_per_count, dtype=np.float64)

    @classmethod
    def concatenate(cls, blocks: list[FrameBlock]) -> FrameBlock:
        """One block from consecutive blocks of the same device."""
        if not blocks:
            raise InvalidValueError("cannot concatenate an empty list of blocks")
        info = blocks[0].info
        if any(b.info != info for b in blocks):
            raise InvalidValueError("cannot concatenate blocks from different devices")
        return cls(
            info,
            np.concatenate([b.counts for b in blocks]),
            np.concatenate([b.seq for b in blocks]),
            np.concatenate([b.device_time_us for b in blocks]),
            np.concatenate([b.host_time_s for b in blocks]),
            _concatenate_optional([b.jaw_gap_mm for b in blocks], blocks),
            _concatenate_optional([b.lsl_time_s for b in blocks], blocks),
        )

    def slice(self, start: int, stop: int) -> FrameBlock:
        return FrameBlock(
            self.info,
            self.counts[start:stop],
            self.seq[start:stop],
            self.device_time_us[start:stop],
            self.host_time_s[start:stop],
            None if self.jaw_gap_mm is None else self.jaw_gap_mm[start:stop],
            None if self.lsl_time_s is None else self.lsl_time_s[start:stop],
        )


class SourceState(enum.Enum):
    """Life of a source. Only STREAMING means the picture is live."""

    CONNECTING = "connecting"
    STREAMING = "streaming"
    STALLED = "stalled"
    DISCONNECTED = "disconnected"
    STOPPED = "stopped"

    @property
    def is_live(self) -> bool:
        return self is SourceState.STREAMING


@dataclass
class SourceStats:
    """Counters a source keeps; a snapshot is returned by ``FrameSource.stats``."""

    frames: int = 0
    corrupt: int = 0
    dropped: int = 0
    reconnects: int = 0
    skipped_before_hello: int = 0  # valid FRAMEs that came before any HELLO (not a loss of the link)
    # at a reconnect, packets the device numbered before the first one this host read (sent before
    # the port was reopened, or discarded by the open's flush), counted from the device's seq
    unread_at_reconnect: int = 0
    dropped_inferred: int = 0  # of ``dropped``, those inferred from timing (a board without a sequence number)
    zero_frames: int = 0  # frames whose every value was 0 (devices.silence: a silent sensor is a fault)

    def snapshot(self) -> SourceStats:
        return dataclasses.replace(self)


@dataclass(frozen=True)
class StateChange:
    """A state transition with its host time (``time.monotonic()``) and a reason."""

    state: SourceState
    host_time_s: float
    reason: str = ""


@dataclass(frozen=True)
class StatusMessage:
    """A STATUS packet from the device (0 ok, 1 over-range, 2 saturated, 3 low supply, >=100 vendor)."""

    code: int
    text: str
    device_time_us: int = 0
    host_time_s: float = 0.0


@runtime_checkable
class FrameSource(Protocol):
    """What every source of frames provides (serial, emulator client, simulator, replay).

    ``start()`` begins I/O on the source's own worker thread; ``read(timeout)``
    returns the frames that arrived since the last read as one block, or None
    if none arrived within ``timeout`` seconds; ``stop()`` ends the worker and
    is idempotent. ``info`` is None until the device has described itself.
    ``state_changes()`` and ``status_messages()`` drain what happened since the
    last call (a recorder writes them as events). ``error`` is what ended the
    worker, if anything did (a refused LSL stream, a failed read): the source
    is then DISCONNECTED for good. ``devices.threaded_source`` implements all of
    it but the reading of the device itself.
    """

    error: BaseException | None

    @property
    def info(self) -> DeviceInfo | None: ...

    @property
    def state(self) -> SourceState: ...

    @property
    def stats(self) -> SourceStats: ...

    def start(self) -> None: ...

    def read(self, timeout: float = 0.0) -> FrameBlock | None: ...

    def stop(self) -> None: ...

    def state_changes(self) -> list[StateChange]: ...

    def status_messages(self) -> list[StatusMessage]: ...


@dataclass
class StateLog:
    """Bounded record of state changes, newest last."""

    limit: int = 1000
    changes: list[StateChange] = field(default_factory=list)

    def append(self, change: StateChange) -> None:
        self.changes.append(change)
        if len(self.changes) > self.limit:
            del self.changes[: len(self.changes) - self.limit]


@runtime_checkable
class FrameGenerator(Protocol):
    """Something that computes frames on demand, in time order (synthetic or simulated).

    ``generate(n)`` returns the next n frames as int16 counts ``(n, rows, cols, 2)``
    at ``info.sample_rate_hz``. The emulator streams one over a pty; the simulated
    source paces one as a FrameSource. ``last_jaw_gaps_mm()`` is the jaw gap (mm)
    at each frame ``generate`` just made, or None for a generator without a jaw.
    """

    @property
    def info(self) -> DeviceInfo: ...

    def generate(self, n: int) -> np.ndarray: ...

    def last_jaw_gaps_mm(self) -> np.ndarray | None: ...
