"""Decoding a board of a device file's [wire] (text lines, binary frames) against protocol v1, same frames.

Run: ``python -m benchmarks.bench_boards``. The same 16 x 8 x 2 frames are encoded
as protocol v1, as comma-separated text lines (with a CRC-16 and as plain
integers) and as binary frames (a counter and a CRC-16), then decoded in 4 KiB
reads, as a serial read delivers them; each line prints the decoder's time per
second of a 1 kHz stream and its ratio to v1's, best of alternated repeats.
"""

from __future__ import annotations

import sys
import time
import tomllib
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.emulator import default_info  # noqa: E402
from devices.protocol import StreamDecoder, encode_frames, encode_hello  # noqa: E402
from feedback.device_config import parse_device_config  # noqa: E402

FRAMES = 4000
CHUNK_BYTES = 4096
REPEATS = 7
DEVICE = ("[device]\nrows = 16\ncols = 8\npitch_mm = 1.0\nsample_rate_hz = 1000.0\nvolts_per_count = [1e-6, 1e-5]\n"
          "[films]\nrigid_mv_per_n = 5.776\ntotal_mv_per_n = 66.0\n[amplifier]\ntau_s = 2.0\n[sensor]\n"
          "area_ratio = 11.6\n")
WIRES = {
    "text, plain integers": '[wire]\nformat = "text"\ndelimiter = ","\n',
    "text, a counter and CRC-16": '[wire]\nformat = "text"\ndelimiter = ","\nleading = ["seq"]\nchecksum = "crc16"\n',
    "binary, a counter and CRC-16": '[wire]\nformat = "binary"\nsync = "AA 55"\n'
                                    'header = [{field = "seq", type = "uint16"}]\nchecksum = "crc16"\n',
}


def _decode_s(make, chunks) -> float:
    dec = make()
    t = time.perf_counter()
    frames = 0
    for i, chunk in enumerate(chunks):
        for event in dec.feed(chunk, 1e6 + i * 0.001):
            if hasattr(event, "counts"):
                frames += len(event)
    elapsed = time.perf_counter() - t
    assert frames >= FRAMES - 1, frames
    return elapsed


def main() -> None:
    rng = np.random.default_rng(0)
    counts = rng.integers(-2000, 2000, size=(FRAMES, 16, 8, 2), dtype=np.int16)
    times = np.arange(FRAMES, dtype=np.uint64) * 1000
    v1 = encode_hello(default_info(16, 8, 1000.0), 0, 0) + encode_frames(counts, 1, times)
    streams = {"protocol v1": (lambda: StreamDecoder(synced=True), v1)}
    for name, wire in WIRES.items():
        cfg = parse_device_config(tomllib.loads(DEVICE + wire), name)
        enc = cfg.wire.encoder(cfg.info)
        data = enc.start() + b"".join(enc.frames(counts, 0, times))
        streams[name] = (lambda cfg=cfg: cfg.wire.decoder(cfg.info), data)
    chunked = {n: (make, [d[i:i + CHUNK_BYTES] for i in range(0, len(d), CHUNK_BYTES)])
               for n, (make, d) in streams.items()}
    best = {n: float("inf") for n in chunked}
    for _ in range(REPEATS):
        for n, (make, chunks) in chunked.items():
            best[n] = min(best[n], _decode_s(make, chunks))
    base = best["protocol v1"]
    print(f"decode of {FRAMES} frames of 16 x 8 x 2 in {CHUNK_BYTES} B reads (best of {REPEATS}, alternated)")
    for n, s in best.items():
        mb = len(streams[n][1]) / FRAMES * 1000 / 1e6
        print(f"  {n:30s} {s / FRAMES * 1e3 * 1000:7.1f} ms per s of a 1 kHz stream ({mb:.2f} MB/s on the wire); "
              f"{s / base:5.2f} x protocol v1")


if __name__ == "__main__":
    main()
