"""What every board decoder shares: the value layout, counted rejects, frame times and sequence gaps.

A decoder turns bytes into events (``DeviceInfo``, ``FrameBlock``, ``StatusMessage``)
and counts what it could not use. ``FrameDecoder`` is the base of the decoders
of boards described by their device file (``text``, ``binary``): the device is
known before the first byte, so it is described at once; each format writes
only ``_parse`` (bytes to frame values) and hands each frame to ``_frame``.

Times. A frame with the board's own clock (a ``time`` field) keeps it. A frame
without one gets a clock made from its arrival, corrected by the nominal rate
(``ArrivalClock``): frames are ``1 / sample_rate_hz`` apart, and a chunk whose
newest frame arrives later than that spacing allows, by more than the link's
jitter, means frames were lost before it: as many as the delay is periods,
counted in ``dropped`` and in ``dropped_inferred``. A sequence field instead
counts losses exactly (``dropped`` only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.decoders.cycles import ReencodedCycle
from devices.errors import InvalidValueError
from devices.rejects import RejectLog
from devices.toml_schema import Integer, Number, Section, Text
from devices.types import DeviceInfo, FrameBlock

# the keys every [wire] section has, and those of the formats that lay out plain values
COMMON_FIELDS = {
    "baudrate": Integer(50, 20_000_000, default=None),
    "stall_timeout_s": Number(0.0, 60.0, lo_open=True, unit="s", default=None),
}
LAYOUT_FIELDS = {
    "order": Text(choices=("row-major", "column-major"), default="row-major"),
    "films_layout": Text(choices=("interleaved", "blocks"), default="interleaved"),
    "scale": Number(unit="counts per unit", default=1.0),
    "offset": Number(unit="counts", default=0.0),
}
INT16_MIN, INT16_MAX = -32768, 32767
BOARD_BAUDRATE = 115200  # a text or binary board's, unless its [wire] says


@dataclass(frozen=True)
class ValueLayout:
    """Where each of a frame's ``rows * cols * films`` values goes, and how a value becomes counts.

    ``order``: taxels row by row (``row-major``) or column by column; ``films_layout``:
    a taxel's films next to each other (``interleaved``: rigid, total, rigid, ...) or
    every taxel's first film, then every taxel's second (``blocks``). Counts are
    ``round(value * scale + offset)`` and must fit int16.
    """

    rows: int
    cols: int
    films: int
    order: str = "row-major"
    films_layout: str = "interleaved"
    scale: float = 1.0
    offset: float = 0.0

    @classmethod
    def of(cls, section: Section, info: DeviceInfo) -> ValueLayout:
        if section["scale"] == 0:
            section.out_of_range("scale", "must not be 0")
        return cls(info.rows, info.cols, info.films, section["order"], section["films_layout"],
                   section["scale"], section["offset"])

    @property
    def values(self) -> int:
        return self.rows * self.cols * self.films

    def _wire_shape(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """The shape values arrive in, and the axes that take it to (rows, cols, films)."""
        r, c, f = self.rows, self.cols, self.films
        taxel = (r, c) if self.order == "row-major" else (c, r)
        taxel_axes = (0, 1) if self.order == "row-major" else (1, 0)
        if self.films_layout == "interleaved":
            return (*taxel, f), (*taxel_axes, 2)
        return (f, *taxel), (2, *taxel_axes)

    def problem(self, values: np.ndarray) -> str | None:
        """Why one frame's values cannot be counts (NaN, infinite, beyond int16 after scale and offset), or None."""
        scaled = values * self.scale + self.offset
        finite = np.isfinite(scaled)
        rounded = np.rint(np.where(finite, scaled, 0.0))
        fits = finite & (rounded >= INT16_MIN) & (rounded <= INT16_MAX)
        if fits.all():
            return None
        j = int(np.flatnonzero(~fits)[0])
        x = float(values[j])
        if not math.isfinite(x):
            return f"value {j + 1} is {x!r}, not a finite number"
        return (f"value {j + 1} = {x:g} is out of range: {rounded[j]:.0f} counts after scale {self.scale:g} "
                f"and offset {self.offset:g}, beyond -32768..32767")

    def counts(self, values: np.ndarray) -> np.ndarray:
        """Checked values ``(n, values)`` -> int16 counts ``(n, rows, cols, films)``."""
        v = np.asarray(values, dtype=np.float64)
        if self.scale != 1.0 or self.offset != 0.0:
            v = v * self.scale + self.offset
        shape, axes = self._wire_shape()
        wire = np.rint(v).astype(np.int16).reshape(-1, *shape)
        return np.ascontiguousarray(np.transpose(wire, (0, *(int(a) + 1 for a in np.argsort(axes)))))

    def values_of(self, counts: np.ndarray) -> np.ndarray:
        """The inverse of ``counts``: a board's values ``(n, values)`` (float64) for int16 counts."""
        c = np.asarray(counts, dtype=np.float64)
        shape, axes = self._wire_shape()
        wire = np.transpose(c, (0, *(a + 1 for a in axes)))
        return ((wire.reshape(c.shape[0], -1) - self.offset) / self.scale)


class BoardWire:
    """Base of the wires of boards described by a device file: the value layout, the baud rate (115200 by
    default) and the stall timeout of a checked ``[wire]`` section, for one device."""

    name = ""

    def __init__(self, section: Section, info: DeviceInfo) -> None:
        self.section = section
        self.layout = ValueLayout.of(section, info)
        self.baudrate = section["baudrate"] or BOARD_BAUDRATE
        self.stall_timeout_s = section["stall_timeout_s"]


class ArrivalClock:
    """Device times (us) for frames that carry none, from their arrival, at the nominal rate.

    Frames are one period apart. The lateness of each read's newest frame (its
    arrival less its nominal time) is followed by a floor that drops at once and
    rises slowly (a board a little slower than nominal). A read whose newest
    frame is later than the floor by more than ``threshold_s`` (four periods, at
    least 20 ms: a link's jitter and a board's few-percent rate error stay below
    it) is suspect; if the next read is late too, frames were lost before it, as
    many as the delay is periods, and the clock skips them. One late read alone is
    the link's delay (a host that was not scheduled), not a loss: it takes the
    next read to tell, so an inferred loss is placed one read late. Losses shorter
    than the threshold cannot be told from jitter.
    """

    RISE = 0.02  # of the lateness above the floor, what the floor takes per read

    def __init__(self, rate_hz: float, threshold_s: float | None = None) -> None:
        self.period_s = 1.0 / rate_hz
        self.threshold_s = threshold_s if threshold_s is not None else max(4 * self.period_s, 0.020)
        self._anchor_s: float | None = None
        self._next = 0  # index of the next frame on the nominal grid
        self._floor = 0.0
        self._suspect = False  # the last read was late beyond the threshold
        self.inferred = 0

    def stamp(self, n: int, arrival_s: float) -> tuple[np.ndarray, int]:
        """Grid indices of the next ``n`` frames, all arrived at ``arrival_s``, and the frames inferred lost
        just before them."""
        missing = 0
        if self._anchor_s is None:
            self._anchor_s = arrival_s - (n - 1) * self.period_s
        else:
            late = arrival_s - (self._anchor_s + (self._next + n - 1) * self.period_s)
            if self._suspect and late - self._floor > self.threshold_s:  # late again: frames were lost
                missing = int(round((late - self._floor) / self.period_s))
                late -= missing * self.period_s
            self._suspect = late - self._floor > self.threshold_s
            if late < self._floor:
                self._floor = late
            elif not self._suspect:
                self._floor += (late - self._floor) * self.RISE
        self._next += missing
        idx = self._next + np.arange(n, dtype=np.int64)
        self._next += n
        self.inferred += missing
        return idx, missing


class Sequence:
    """A board's frame counter of ``bits`` bits: frames lost between counts, a restart when it jumps back."""

    def __init__(self, bits: int) -> None:
        self.modulus = 1 << bits
        self.last: int | None = None

    def gap(self, seq: int) -> int:
        if self.last is None:
            self.last = seq
            return 0
        step = (seq - self.last) % self.modulus
        self.last = seq
        if step == 0 or step > self.modulus // 2:  # repeated or backwards: the board restarted
            return 0
        return step - 1


class BoardClock:
    """A board's time field (``ticks`` of ``tick_us`` microseconds, wrapping at ``modulus``) as
    microseconds since its first frame, unwrapped; a step back beyond half the range is a restart."""

    def __init__(self, tick_us: float, modulus: int | None) -> None:
        self.tick_us, self.modulus = tick_us, modulus
        self._last: int | None = None
        self._us = 0.0

    def time_us(self, ticks: int, period_us: float) -> float:
        if self._last is None:
            self._last = ticks
            return 0.0
        step = ticks - self._last
        if self.modulus is not None:
            step %= self.modulus
            if step > self.modulus // 2:
                step = None
        elif step <= 0:
            step = None
        self._last = ticks
        self._us += period_us if step is None else step * self.tick_us
        return self._us


class FrameDecoder:
    """Base of the decoders of boards described by a device file (see the module docstring).

    A subclass writes ``_parse(data, host_time_s)`` and calls ``self._frame(values,
    where, text, seq=, ticks=)`` with each whole frame's values, or
    ``self.rejects.add(where, why, text)`` for what it cannot parse.
    """

    def __init__(self, info: DeviceInfo, layout: ValueLayout, *, seq_bits: int | None = None,
                 tick_us: float | None = None, tick_modulus: int | None = None) -> None:
        if layout.values != info.rows * info.cols * info.films:
            raise InvalidValueError("the value layout does not match the device")
        self._described = info
        self.layout = layout
        self.info: DeviceInfo | None = None
        self.rejects = RejectLog()
        self.packets = 0  # frames parsed whole (kept or not)
        self.frames = 0  # frames delivered
        self.dropped = 0
        self.dropped_inferred = 0
        self.skipped_before_hello = 0  # a board described by its file has no HELLO to wait for
        self._seq = Sequence(seq_bits) if seq_bits else None
        self._board_clock = BoardClock(tick_us, tick_modulus) if tick_us else None
        self._arrival = ArrivalClock(info.sample_rate_hz)
        self._period_us = 1e6 / info.sample_rate_hz
        self._index = 0  # frames on the stream's grid so far (delivered and lost)
        self._last_board_us: float | None = None
        self._values: list[np.ndarray] = []  # the frames of the chunk being decoded
        self._board: list[tuple[int | None, int | None]] = []  # their seq and clock fields

    @property
    def corrupt(self) -> int:
        return self.rejects.count

    @property
    def last_seq(self) -> int | None:
        """The board's counter on the newest frame (None: it has none, or no frame yet): what a
        reconnect's join counts from."""
        return None if self._seq is None else self._seq.last

    @property
    def seq_modulus(self) -> int:
        return 0 if self._seq is None else self._seq.modulus

    @property
    def last_error(self) -> str:
        return self.rejects.last_error

    def report(self) -> dict:
        """What the format adds to a parse report; nothing by default."""
        return {}

    def feed(self, chunk: bytes, host_time_s: float) -> list:
        events: list = []
        if self.info is None:
            self.info = self._described
            events.append(self.info)
        self._parse(bytes(chunk), host_time_s)
        if self._values:
            events.append(self._block(host_time_s))
        return events

    def _parse(self, data: bytes, host_time_s: float) -> None:
        raise NotImplementedError

    def _frame(self, values: np.ndarray, where: str, text: str | bytes = "", *, seq: int | None = None,
               ticks: int | None = None) -> None:
        """One whole frame's values (float64, ``layout.values`` of them) from the board: kept, or rejected
        (NaN, out of range) with ``where`` and ``text`` for the report."""
        self.packets += 1
        why = self.layout.problem(values)
        if why is not None:
            self.rejects.add(where, why, text)
            return
        self._values.append(values)
        self._board.append((seq, ticks))

    def _block(self, host_time_s: float) -> FrameBlock:
        """The frames parsed from one chunk as one block, with their times; losses counted."""
        counts = self.layout.counts(np.stack(self._values))
        board, self._values, self._board = self._board, [], []
        n = len(board)
        index = np.empty(n, np.int64)
        time_us = np.empty(n, np.float64)
        if self._board_clock is None and self._seq is None:
            idx, missing = self._arrival.stamp(n, host_time_s)
            self.dropped += missing
            self.dropped_inferred += missing
            index[:] = idx
            time_us[:] = idx * self._period_us
        else:
            for i, (seq, ticks) in enumerate(board):
                if self._seq is not None and self._seq.last is None:
                    self._index = seq  # the board's counter numbers the frames (seq), unwrapped
                skip = self._seq.gap(seq) if self._seq is not None else 0
                if self._board_clock is not None:
                    t = self._board_clock.time_us(ticks, self._period_us)
                    if self._seq is None and self._last_board_us is not None:
                        # no counter: frames lost are inferred from the board's own clock
                        steps = (t - self._last_board_us) / self._period_us
                        skip = int(round(steps)) - 1 if steps > 1.5 else 0
                        self.dropped_inferred += skip
                    self._last_board_us = t
                    time_us[i] = t
                else:
                    time_us[i] = (self._index + skip) * self._period_us
                self.dropped += skip
                self._index += skip
                index[i] = self._index
                self._index += 1
        self.frames += n
        return FrameBlock(self.info, counts, (index % (1 << 32)).astype(np.uint32),
                          np.rint(time_us).astype(np.uint64), np.full(n, host_time_s))


class BoardEncoder:
    """Base of the encoders of boards described by a device file: frames only (no HELLO, JAW or STATUS).

    A subclass writes ``frames(counts, first_seq, device_time_us)``: each frame's
    bytes, one item per frame (the emulator's FIFO keeps frames whole).
    """

    sends_status = False

    def __init__(self, wire, info: DeviceInfo) -> None:
        self.wire, self.info = wire, info

    def start(self) -> bytes:
        """What the board sends when it starts (a connection opens)."""
        return b""

    def hello(self, info: DeviceInfo, seq: int, device_time_us: int) -> bytes:
        return b""

    def jaw(self, gap_um: int, seq: int, device_time_us: int) -> bytes:
        return b""

    def status(self, code: int, text: str, seq: int, device_time_us: int) -> bytes:
        raise InvalidValueError(f"a {self.wire.name} board sends no STATUS messages")

    def cycle(self, counts: np.ndarray):
        """The frames of a table of counts, for the emulator to send by row (``devices.decoders.cycles``):
        a format that encodes no pieces once encodes each frame as it is sent."""
        return ReencodedCycle(self, counts)
