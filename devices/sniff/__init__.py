"""Guess how an unknown board sends its frames, from a few seconds of its bytes: a ``[wire]`` section to paste.

``propose(data, arrivals)`` looks at the bytes a port sent (and when each read
arrived) and returns a ``Proposal``: the ``[wire]`` keys it found, what it saw
(comments for a person) and how many values a frame holds, which the device
file's ``[device]`` must match (rows x cols x films). It recognises:

- protocol v1 (COBS packets with Palpate's magic and a valid CRC): no section needed;
- text: the line ending, a prefix common to the data lines, a ``*HH`` checksum,
  the delimiter that splits every line into the same number of numbers,
  integers or floats, a leading counter or clock column, a frame marker line
  or a blank line between frames (with the lines between them), header lines
  at the start, and the line rate;
- binary: the period of the stream (a byte pattern that repeats every L
  bytes), the sync bytes (the constant bytes at that period), a counter or a
  length field after them, a checksum at the end (each kind tried over each
  range, both byte orders) and a guess of the value type from how the bytes vary.

What cannot be known from bytes alone (how many rows and columns, films per
taxel) is left to the person, with the number the frame's values must make.
"""

from __future__ import annotations

import struct
import zlib

from devices.sniff.binary import propose_binary
from devices.sniff.proposal import Proposal
from devices.sniff.text import propose_text

PRINTABLE = frozenset(range(32, 127)) | {9, 10, 13}


def propose(data: bytes, arrivals: list[tuple[float, int]] | None = None) -> Proposal | None:
    """A proposal for the bytes a board sent (``arrivals``: (host time s, bytes) of each read), or None."""
    if not data:
        return None
    arrivals = arrivals or []
    if _looks_like_v1(data):
        return Proposal("palpate-v1", notes=["protocol v1 packets (COBS, magic PT, valid CRCs): the board "
                                             "describes itself; no [wire] section is needed"])
    printable = sum(1 for b in data[:65536] if b in PRINTABLE) / min(len(data), 65536)
    if printable >= 0.97:
        return propose_text(data, arrivals)
    return propose_binary(data, arrivals)


def _looks_like_v1(data: bytes) -> bool:
    from cobs import cobs

    good = 0
    for run in data.split(b"\x00")[1:-1][:50]:
        try:
            body = cobs.decode(run)
        except cobs.DecodeError:
            continue
        if len(body) >= 22 and body[:2] == b"PT" and struct.unpack_from("<I", body, len(body) - 4)[0] == \
                zlib.crc32(body[:-4]):
            good += 1
    return good >= 3
