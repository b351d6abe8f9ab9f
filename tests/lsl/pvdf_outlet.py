"""An LSL outlet of raw PVDF frames written with pylsl alone (no Palpate code).

What another lab's program would publish, following docs/lsl.md: int16,
rows x cols x 2 channels in [row][col][channel] order, desc/palpate fields.
Counts are a known pattern: frame k, taxel (r, c), film f -> (k + 7*r + 3*c + f) % 2000 - 1000.

    python pvdf_outlet.py NAME ROWS COLS RATE SECONDS [--fault KIND]

Faults make a malformed stream: channels (one channel too many), float32
(wrong format), no-desc, bad-rows (rows = "sixteen"), rate (nominal rate
differs from desc), type (type EEG); stall sends nothing from 3 s to 4 s after
the start (the frames of that second are never sent). Prints "ready" once the
outlet exists.
"""

import sys
import time

import numpy as np
import pylsl


def pattern(first: int, n: int, rows: int, cols: int) -> np.ndarray:
    k = np.arange(first, first + n)[:, None, None, None]
    r = np.arange(rows)[None, :, None, None]
    c = np.arange(cols)[None, None, :, None]
    f = np.arange(2)[None, None, None, :]
    return ((k + 7 * r + 3 * c + f) % 2000 - 1000).astype(np.int16)


def main() -> None:
    name, rows, cols, rate, seconds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), \
        float(sys.argv[4]), float(sys.argv[5])
    fault = sys.argv[7] if len(sys.argv) > 7 and sys.argv[6] == "--fault" else ""
    channels = rows * cols * 2 + (1 if fault == "channels" else 0)
    fmt = "float32" if fault == "float32" else "int16"
    kind = "EEG" if fault == "type" else "PVDF"
    nominal = rate * 2 if fault == "rate" else rate
    info = pylsl.StreamInfo(name, kind, channels, nominal, fmt, f"independent-{name}")
    if fault != "no-desc":
        d = info.desc().append_child("palpate")
        d.append_child_value("rows", "sixteen" if fault == "bad-rows" else str(rows))
        d.append_child_value("cols", str(cols))
        d.append_child_value("pitch_mm", "1.5")
        d.append_child_value("volts_per_count_rigid", "1e-06")
        d.append_child_value("volts_per_count_total", "1e-05")
        d.append_child_value("device_id", "independent-outlet")
        d.append_child_value("sample_rate_hz", str(rate))
    outlet = pylsl.StreamOutlet(info)
    print("ready", flush=True)
    chunk = max(1, int(rate * 0.01))  # 10 ms chunks
    sent = 0
    t0 = pylsl.local_clock()
    while pylsl.local_clock() - t0 < seconds:
        due = int((pylsl.local_clock() - t0) * rate)
        if fault == "stall" and 3.0 <= pylsl.local_clock() - t0 < 4.0:
            sent = due
        elif due - sent >= chunk:
            n = due - sent
            frames = pattern(sent, n, rows, cols).reshape(n, rows * cols * 2)
            if fault == "channels":
                frames = np.concatenate([frames, np.zeros((n, 1), np.int16)], axis=1)
            outlet.push_chunk(frames.astype(np.float32) if fmt == "float32" else frames,
                              t0 + (sent + n - 1) / rate)
            sent += n
        time.sleep(0.002)
    time.sleep(0.5)


if __name__ == "__main__":
    main()
