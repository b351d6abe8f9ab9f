"""Publishing on LSL: map latency to an inlet in another process, and CPU cost (16x8, 64x64).

    python -m benchmarks.bench_lsl  (or python -m benchmarks.run lsl)

LSL stays on loopback: this sets LSLAPICFG to .ci/lsl-loopback.cfg before pylsl
loads. For each shape, synthetic 1 kHz frames in blocks of 8 (what the serial
source hands over, about 8 ms apart):

- CPU: the same blocks through the pipeline alone, then pipeline + publishing
  maps/force/events, then also the raw frames, each with an inlet subscribed in
  another process; CPU seconds of this process (liblsl's threads included) per
  second of data, and the ratio against the pipeline alone.
- Latency: paced in real time; each block is stamped on arrival; the other
  process's inlet takes (its receipt time - the map's time stamp) on the shared
  LSL clock (same machine). The baseline is in-process: arrival to the map the
  pipeline makes from it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ["LSLAPICFG"] = str(ROOT / ".ci" / "lsl-loopback.cfg")
if __package__ in (None, ""):
    sys.path.insert(0, str(ROOT))

CPU_SECONDS = 20
LATENCY_SECONDS = 15
BLOCK = 8
SHAPES = ((16, 8), (64, 64))

CONSUMER = r"""
import json, sys, time, pylsl
tag, names = sys.argv[1], sys.argv[2].split(",")
inlets = {}
t0 = time.monotonic()
while len(inlets) < len(names) and time.monotonic() - t0 < 30:
    for info in pylsl.resolve_bypred(f"contains(source_id, '{tag}')", len(names), 1.0):
        if info.name() in names and info.name() not in inlets:
            inlet = pylsl.StreamInlet(info, max_buflen=30)
            inlet.time_correction(timeout=5.0)
            inlet.open_stream(timeout=5.0)
            inlets[info.name()] = inlet
print("subscribed", flush=True)
lat, received = [], {n: 0 for n in names}
while True:
    quiet = True
    for name, inlet in inlets.items():
        data, stamps = inlet.pull_chunk(timeout=0.0, max_samples=100000, as_numpy=True)
        now = pylsl.local_clock()
        if len(stamps):
            quiet = False
            received[name] += len(stamps)
            if name == "palpate-map":
                lat.extend((now - stamps).tolist())
    if quiet:
        if sys.stdin in __import__("select").select([sys.stdin], [], [], 0.0005)[0]:
            if sys.stdin.readline().strip() == "reset":
                lat = []
                print("ok", flush=True)
                continue
            break
print(json.dumps({"latency_s": lat, "received": received}), flush=True)
"""


def _device(rows: int, cols: int):
    from devices.types import DeviceInfo
    from feedback.device_config import DeviceConfig, load_device_config

    base = load_device_config()
    info = DeviceInfo(rows, cols, 1000.0, base.info.volts_per_count, base.info.pitch_mm,
                      f"bench-{rows}x{cols}")
    return DeviceConfig(info, float(base.rigid_mv_per_n.mean()), float(base.total_mv_per_n.mean()),
                        base.tau_s, base.area_ratio, "bench")


def _blocks(info, seconds: float):
    from devices.emulator import SyntheticGenerator

    n = int(seconds * info.sample_rate_hz)
    counts = SyntheticGenerator(info, amplitude_counts=3000.0, seed=1).generate(n)
    return [counts[a:a + BLOCK] for a in range(0, n - BLOCK + 1, BLOCK)]


def _block(info, counts, first: int, host_s: float):
    from devices.types import FrameBlock

    k = np.arange(first, first + len(counts))
    return FrameBlock(info, counts, k.astype(np.uint32), (k * 1000).astype(np.uint64),
                      np.full(len(counts), host_s))


class _Consumer:
    def __init__(self, tag: str, names: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", CONSUMER, tag, ",".join(names)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=dict(os.environ))

    def wait_subscribed(self) -> None:
        assert self.proc.stdout.readline().strip() == "subscribed"

    def finish(self) -> dict:
        self.proc.stdin.write("done\n")
        self.proc.stdin.flush()
        out = json.loads(self.proc.stdout.readline())
        self.proc.wait(10)
        return out


def _run(device, blocks, *, publish: bool, raw: bool, paced: bool, tag: str):
    """CPU seconds, in-process arrival-to-map latencies, and the consumer's result."""
    from app.lsl_publish import LslPublisher
    from feedback.pipeline import Pipeline

    info = device.info
    pipeline = Pipeline(device)
    rate = info.sample_rate_hz / pipeline.hop_frames
    consumer = pub = None
    if publish:
        pub = LslPublisher(raw=raw, source_label=tag)
        pub.prepare(info, rate)
        names = ["palpate-map", "palpate-force", "palpate-events"] + (["palpate-frames"] if raw else [])
        consumer = _Consumer(tag, names)
        consumer.wait_subscribed()
    in_process = []
    t_wall0 = time.monotonic()
    cpu0 = time.process_time()
    for i, counts in enumerate(blocks):
        if paced:
            due = t_wall0 + (i + 1) * BLOCK / info.sample_rate_hz
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        arrival = time.monotonic()
        block = _block(info, counts, i * BLOCK, arrival)
        maps = pipeline.process(block)
        if maps:
            in_process.append(time.monotonic() - arrival)
        if pub is not None:
            pub.publish(block, maps, rate)
    cpu = time.process_time() - cpu0
    result = None
    if consumer is not None:
        time.sleep(0.5)
        result = consumer.finish()
        pub.close()
    return cpu, np.array(in_process), result


def _pct(a, q) -> float:
    return float(np.percentile(a, q) * 1e3) if len(a) else float("nan")


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; LSLAPICFG "
          f"{os.environ['LSLAPICFG']}", flush=True)
    for rows, cols in SHAPES:
        device = _device(rows, cols)
        blocks = _blocks(device.info, CPU_SECONDS)
        seconds = len(blocks) * BLOCK / device.info.sample_rate_hz
        tag = f"bench-{os.getpid()}-{rows}x{cols}"
        cpu_base, _, _ = _run(device, blocks, publish=False, raw=False, paced=False, tag=tag)
        cpu_pub, _, got = _run(device, blocks, publish=True, raw=False, paced=False, tag=tag + "a")
        cpu_raw, _, got_raw = _run(device, blocks, publish=True, raw=True, paced=False, tag=tag + "b")
        print(f"{rows}x{cols} at 1 kHz, {seconds:.0f} s of data in blocks of {BLOCK}:")
        print(f"  cpu pipeline alone:          {cpu_base / seconds * 100:6.1f} % of a core")
        print(f"  cpu + maps, force, events:   {cpu_pub / seconds * 100:6.1f} % of a core "
              f"(ratio {cpu_pub / cpu_base:.2f} vs the pipeline alone; "
              f"{got['received']['palpate-map']} maps received)")
        print(f"  cpu + raw frames as well:    {cpu_raw / seconds * 100:6.1f} % of a core "
              f"(ratio {cpu_raw / cpu_base:.2f}; {got_raw['received']['palpate-frames']} "
              f"frames received of {len(blocks) * BLOCK})")
        lat_blocks = blocks[:int(LATENCY_SECONDS * device.info.sample_rate_hz / BLOCK)]
        _, in_proc, got_lat = _run(device, lat_blocks, publish=True, raw=True, paced=True,
                                   tag=tag + "c")
        lat = np.array(got_lat["latency_s"])
        print(f"  map latency, arrival to inlet in another process (paced, with raw frames): "
              f"p50 {_pct(lat, 50):.2f} ms, p99 {_pct(lat, 99):.2f} ms over {len(lat)} maps")
        print(f"  baseline in-process arrival to map: p50 {_pct(in_proc, 50):.2f} ms, "
              f"p99 {_pct(in_proc, 99):.2f} ms -> ratio p50 {_pct(lat, 50) / _pct(in_proc, 50):.1f}, "
              f"p99 {_pct(lat, 99) / _pct(in_proc, 99):.1f}", flush=True)


if __name__ == "__main__":
    main()
