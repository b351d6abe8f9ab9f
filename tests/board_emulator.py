"""A board on a pty, written apart from Palpate's emulator: Palpate's decoders are checked against it.

It imports nothing of ``devices/`` (nor of ``feedback/``): its frames are laid
out, numbered and checksummed here, from the formats' descriptions in
docs/protocol.md, as a lab's firmware would write them. Each frame's values
come from ``values(k)``; what was sent is kept (``sent``: frame number, the
values, whether the bytes were damaged on purpose), so a test compares what
Palpate delivered with what the board sent.
"""

from __future__ import annotations

import binascii
import json
import os
import random
import select
import signal
import struct
import subprocess
import sys
import time
import tty
import zlib

import numpy as np


def pattern(k: int, n_values: int, lo: int = -2000, span: int = 4000) -> np.ndarray:
    """Frame k's values, within [lo, lo + span): distinct per position, and per frame over ``span`` frames."""
    i = np.arange(n_values)
    return lo + (k * 31 + i * 13) % span


def xor8(data: bytes) -> int:
    out = 0
    for b in data:
        out ^= b
    return out


def crc16_ccitt_false(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


# ---------------------------------------------------------------- formats: frame k -> bytes

def csv_line(k: int, values: np.ndarray) -> bytes:
    """All values of a frame on one line, comma-separated, CRLF."""
    return ",".join(str(int(v)) for v in values).encode() + b"\r\n"


def nmea_line(k: int, values: np.ndarray) -> bytes:
    """$<frame number>,<values...>*<xor of the bytes between $ and *, two hex digits>\\r\\n."""
    payload = (str(k) + "," + ",".join(str(int(v)) for v in values)).encode()
    return b"$" + payload + b"*%02X\r\n" % xor8(payload)


def matrix_rows(cols: int):
    """A header line "frame K", then one line per row of the matrix, space-separated, LF."""
    def encode(k: int, values: np.ndarray) -> bytes:
        rows = values.reshape(-1, cols)
        return f"frame {k}\n".encode() + b"".join(" ".join(str(int(v)) for v in r).encode() + b"\n"
                                                 for r in rows)
    return encode


def tabs_no_line_end(k: int, values: np.ndarray) -> bytes:
    """Every value followed by a tab, frames back to back, no line end at all."""
    return b"".join(str(int(v)).encode() + b"\t" for v in values)


def sync3_uint16_be(k: int, values: np.ndarray) -> bytes:
    """A 3-byte sync, then the values as big-endian uint16 (no counter, no checksum)."""
    return b"\xa5\x5a\x01" + np.asarray(values, dtype=">u2").tobytes()


def seq_crc16(k: int, values: np.ndarray) -> bytes:
    """AA 55, a little-endian u16 frame counter, the values as little-endian int16, a CRC-16/CCITT-FALSE
    (init 0xFFFF) of the counter and values, little-endian."""
    body = struct.pack("<H", k & 0xFFFF) + np.asarray(values, dtype="<i2").tobytes()
    return b"\xaa\x55" + body + struct.pack("<H", crc16_ccitt_false(body))


def crc32_frame(k: int, values: np.ndarray) -> bytes:
    """0xFE, a u32 length of the rest, the values as little-endian float32, a zlib CRC-32 of all before it."""
    payload = np.asarray(values, dtype="<f4").tobytes()
    head = b"\xfe" + struct.pack("<I", len(payload))
    return head + payload + struct.pack("<I", zlib.crc32(head + payload))


# ---------------------------------------------------------------- the board

BOARD_BUFFER_BYTES = 32768  # a USB serial chip's: a host late by tens of ms loses nothing

FORMATS = {"csv_line": csv_line, "nmea_line": nmea_line, "tabs_no_line_end": tabs_no_line_end,
           "sync3_uint16_be": sync3_uint16_be, "seq_crc16": seq_crc16, "crc32_frame": crc32_frame}


def encoder(name: str):
    """A format by name; ``matrix_rows:COLS`` for the matrix of COLS columns."""
    if name.startswith("matrix_rows:"):
        return matrix_rows(int(name.split(":")[1]))
    return FORMATS[name]


class Board:
    """Frames of format ``fmt`` at ``rate_hz`` on a pty linked at ``link``, from a process of its own.

    A UART without flow control: what the pty cannot take is not sent (the
    frame is skipped, and not in ``frames_sent()``), a frame is never torn.
    ``damage`` (0..1): the fraction of frames damaged on purpose (a flipped bit,
    a lost byte or inserted bytes, never in the frame's last ``keep_tail``
    bytes: its line end), marked in ``frames_sent()``. ``pause`` (start s, frames):
    that many frames, from that time on, are not sent (the board stopped
    sending; its counter ran on). Its own process, as a real board is its own
    device: a pause of the test's process never holds the board's frames back.
    """

    def __init__(self, link: str, fmt: str, n_values: int, rate_hz: float, *, lo: int = -2000,
                 span: int = 4000, damage: float = 0.0, keep_tail: int = 0, seed: int = 0,
                 pause: tuple[float, int] | None = None) -> None:
        self.link, self.lo, self.span, self.n_values = link, lo, span, n_values
        self._args = [link, fmt, str(n_values), str(rate_hz), str(lo), str(span), str(damage), str(keep_tail),
                      str(seed), json.dumps(pause)]
        self._proc = None
        self._sent: list[tuple[int, np.ndarray, bool]] | None = None

    def __enter__(self) -> Board:
        self._proc = subprocess.Popen([sys.executable, __file__, *self._args], stdout=subprocess.PIPE, text=True)
        line = self._proc.stdout.readline()
        if line.strip() != "ready":
            self._proc.kill()
            raise RuntimeError(f"the board did not start: {line!r}")
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        if self._proc is None:
            return
        self._proc.send_signal(signal.SIGTERM)
        out, _ = self._proc.communicate(timeout=30)
        self._proc = None
        self._sent = [(k, pattern(k, self.n_values, self.lo, self.span), bool(d)) for k, d in json.loads(out)]

    def frames_sent(self) -> list[tuple[int, np.ndarray, bool]]:
        """(frame number, its values, damaged) of every frame sent, in order (once the board stopped)."""
        self.stop()
        return list(self._sent)


def _damaged(rng: random.Random, data: bytes, keep_tail: int) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(3)
    i = rng.randrange(1, len(b) - keep_tail)  # inside the frame (bytes before it would leave it whole)
    if kind == 0:
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:
        del b[i]
    else:
        b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
    return bytes(b)


def _serve(link, fmt, n_values, rate_hz, lo, span, damage, keep_tail, seed, pause) -> list[tuple[int, bool]]:
    encode = encoder(fmt)
    rng = random.Random(seed)
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)
    os.symlink(os.ttyname(slave), link)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    sent, pending, k = [], bytearray(), 0
    paused_from = None  # the first frame of the pause, once it began
    t0 = time.monotonic()
    try:
        while not stop:
            elapsed = time.monotonic() - t0
            due = int(elapsed * rate_hz)
            while k < due:
                if pause is not None and paused_from is None and elapsed >= pause[0]:
                    paused_from = k
                quiet = paused_from is not None and paused_from <= k < paused_from + pause[1]
                if not quiet and len(pending) < BOARD_BUFFER_BYTES:  # room in the board's buffer
                    data = encode(k, pattern(k, n_values, lo, span))
                    damaged = rng.random() < damage
                    pending += _damaged(rng, data, keep_tail) if damaged else data
                    sent.append((k, damaged))
                k += 1
            while pending:
                try:
                    n = os.write(master, pending)
                except BlockingIOError:
                    break
                del pending[:n]
            select.select([], [master] if pending else [], [], 0.002)
            time.sleep(0.0005)
    finally:
        os.unlink(link)
        os.close(master)
        os.close(slave)
    return sent


def main() -> None:
    link, fmt, n_values, rate, lo, span, damage, keep_tail, seed, pause = sys.argv[1:11]
    sent = _serve(link, fmt, int(n_values), float(rate), int(lo), int(span), float(damage), int(keep_tail),
                  int(seed), json.loads(pause))
    print(json.dumps(sent))


# ---------------------------------------------------------------- its device file

def device_file_text(rows: int, cols: int, films: int, rate_hz: float, wire: str) -> str:
    """A device file for the board: its [device], plausible films and amplifier, and ``wire`` ([wire])."""
    if films == 2:
        films_keys = "rigid_mv_per_n = 5.776\ntotal_mv_per_n = 66.0\n[sensor]\narea_ratio = 11.6\n"
        scales = "[1e-6, 1e-5]"
    else:
        films_keys = "force_mv_per_n = 66.0\n"
        scales = "[1e-5]"
    return (f'[device]\nid = "independent-board"\nrows = {rows}\ncols = {cols}\nfilms = {films}\n'
            f"pitch_mm = 1.0\nsample_rate_hz = {rate_hz}\nvolts_per_count = {scales}\n"
            f"[films]\n{films_keys}[amplifier]\ntau_s = 2.0\n{wire}")


if __name__ == "__main__":
    main()
