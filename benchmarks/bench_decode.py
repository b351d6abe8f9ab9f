"""Protocol-v1 decode throughput for 16 x 8 frames, against zlib.crc32 over the same bytes.

Run: ``python -m benchmarks.bench_decode`` (or ``python benchmarks/bench_decode.py``).
The stream is fed to ``StreamDecoder`` in 4 KiB chunks, as a serial read delivers it.
"""

from __future__ import annotations

import sys
import time
import zlib
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.emulator import default_info  # noqa: E402
from devices.protocol import StreamDecoder, encode_frames, encode_hello  # noqa: E402

FRAMES = 20000
CHUNK_BYTES = 4096
REPEATS = 5


def _stream() -> bytes:
    info = default_info(16, 8, 1000.0)
    counts = np.random.default_rng(0).integers(-20000, 20000, size=(FRAMES, 16, 8, 2), dtype=np.int16)
    return encode_hello(info, 0, 0) + encode_frames(counts, 1, np.arange(FRAMES, dtype=np.uint64) * 1000)


def _decode_s(stream: bytes) -> float:
    chunks = [stream[i:i + CHUNK_BYTES] for i in range(0, len(stream), CHUNK_BYTES)]
    dec = StreamDecoder(synced=True)
    t = time.perf_counter()
    frames = 0
    for chunk in chunks:
        for event in dec.feed(chunk, 0.0):
            if hasattr(event, "counts"):
                frames += len(event)
    elapsed = time.perf_counter() - t
    assert frames == FRAMES and dec.corrupt == 0 and dec.dropped == 0
    return elapsed


def _crc_s(stream: bytes) -> float:
    t = time.perf_counter()
    zlib.crc32(stream)
    return time.perf_counter() - t


def main() -> None:
    stream = _stream()
    mb = len(stream) / 1e6
    decode_s = min(_decode_s(stream) for _ in range(REPEATS))
    crc_s = min(_crc_s(stream) for _ in range(REPEATS * 4))
    packets = FRAMES + 1
    print(f"decode_16x8_packets: {packets / decode_s:,.0f} packets/s "
          f"(ratio {(packets / decode_s) / (packets / crc_s):.3f} vs zlib.crc32 over the same bytes)")
    print(f"decode_16x8_throughput: {mb / decode_s:.1f} MB/s "
          f"(ratio {crc_s / decode_s:.3f} vs zlib.crc32 {mb / crc_s:.0f} MB/s)")
    print(f"decode_16x8_at_1khz: {1000 / (packets / decode_s) * 100:.2f} % of a core for a 1 kHz stream "
          f"(ratio {1000 / (packets / decode_s) / 0.05:.3f} vs the 5 % budget)")


if __name__ == "__main__":
    main()
