"""Soak: the real window on an emulator with faults, recording, for 10 minutes; the log checked
against what the emulator sent.

Run under Xvfb (as the tests do):
  QT_QPA_PLATFORM=xcb xvfb-run -a -s "-screen 0 1280x1024x24" python -m benchmarks.bench_soak
(``--duration S``, default 600; ``python -m benchmarks.run soak`` runs the default.)

The emulator (16 x 8 at 1 kHz, its own process) injects a bit flip every 2.3 s,
a 0.5 s stall every 17 s and a 1 s disconnect every 30 s. It decodes every
byte it writes to the pty (after the faults, connection by connection) and
keeps every frame that reached the pty intact: (connection, seq, device time,
CRC-32 of the counts). Packets its transmit FIFO (0.25 s) lost because the
host did not read in time never reach the pty: they are counted apart (as a
device's own FIFO overflow, which the host sees as dropped). The window
(Monitor mode, the serial source, the pipeline, the jaw view) records from its
first HELLO to the end. Afterwards:

- every recorded frame must be one the emulator sent, bit for bit (by CRC), in
  order, once;
- every frame that reached the pty intact must be in the log, from the first
  to the last frame the log holds of each connection; frames sent before the
  window's source (re)joined a connection (the source flushes its input on
  opening and needs a HELLO: up to 0.5 s after a reconnect), or after its last
  frame (still in the pty when the disconnect closed it), are counted apart;
  anything else is an unexplained loss (the host lost bytes the pty delivered),
  and the goal is none;
- memory growth of the window process, and the worst gap between two maps
  drawn, overall and outside the fault windows.

The baseline, printed beside it, is the same emulator's own count of what it
sent: the ratios say how much of it the window kept.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_gui import rss_mb  # noqa: E402  (one reading of the RSS for both benchmarks)

FAULTS = ("bitflip=1@2.3", "stall=0.5@17", "disconnect=1@30")


def _emulate(link: str, out: str, ready, stop) -> None:
    """The emulator, decoding every byte it writes to the pty (after its faults), in its own process."""
    from devices.emulator import Emulator, SyntheticGenerator, default_info
    from devices.faults import Fault
    from devices.protocol import StreamDecoder
    from devices.pty_link import TxFifo
    from devices.types import FrameBlock

    sent: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    state = {"conn": -1, "decoder": None}

    class WatchedFifo(TxFifo):
        def reset(self, data: bytes = b"") -> None:
            super().reset(data)
            if data or state["decoder"] is None:  # a new connection opens with a delimiter
                state["conn"] += 1
                state["decoder"] = StreamDecoder(synced=True)

    real_write = os.write

    def watched_write(fd, data):
        """What reached the pty: only these bytes can reach the host (the FIFO's losses never do)."""
        written = real_write(fd, data)
        if fd == emu._pty.fds[0] and written > 0:  # noqa: SLF001
            for e in state["decoder"].feed(bytes(data[:written]), 0.0):
                if isinstance(e, FrameBlock):
                    flat = e.counts.reshape(len(e), -1)
                    crcs = np.fromiter((zlib.crc32(r) for r in flat), np.uint32, len(e))
                    sent.append((state["conn"], e.seq.copy(), e.device_time_us.copy(), crcs))
        return written

    emu = Emulator(link, SyntheticGenerator(default_info(16, 8, 1000.0), seed=7),
                   faults=[Fault.parse(f) for f in FAULTS], seed=7)
    emu._backlog = WatchedFifo()  # noqa: SLF001 - the benchmark watches the connections
    os.write = watched_write  # this process is the emulator's alone (forked for it)
    emu.start()
    started = time.monotonic()  # the faults' schedule counts from here (CLOCK_MONOTONIC is shared)
    ready.set()
    stop.wait(24 * 3600)
    emu.stop()
    conn = np.concatenate([np.full(len(s), c, np.int64) for c, s, _d, _k in sent])
    np.savez(out, conn=conn, seq=np.concatenate([s for _c, s, _d, _k in sent]),
             dev=np.concatenate([d for _c, _s, d, _k in sent]),
             crc=np.concatenate([k for _c, _s, _d, k in sent]),
             fifo_lost=emu.packets_dropped, frames_generated=emu.frames_sent, started=started)




def run_window(link: str, duration_s: float, record_dir: Path) -> dict:
    from PySide6 import QtCore

    from app.backend import Backend
    from app.qtapp import application, choose_platform, make_settings
    from app.window import MainWindow

    os.environ["PALPATE_SETTINGS"] = str(record_dir / "settings.ini")
    platform = choose_platform(headless=True)
    app = application()
    backend = Backend(record_dir=record_dir)
    win = MainWindow(backend, make_settings(), source_spec=f"serial:{link}", audio=False)
    win.show()
    session = win.session
    out: dict = {"platform": platform, "map_times": [], "mem": []}
    take = session._take

    def counting_take(*args):
        got = take(*args)
        if got:
            out["map_times"].append(time.monotonic())
        return got
    session._take = counting_take
    state = {"rec": None}

    def start_recording():
        if session.info is None:  # no HELLO yet: try again shortly
            QtCore.QTimer.singleShot(100, start_recording)
            return
        state["rec"] = backend.make_recorder(session)
        session.start_recording(state["rec"])
        out["t0"] = time.monotonic()
        out["m0"] = rss_mb()
        QtCore.QTimer.singleShot(int(duration_s * 1000), finish)

    def sample():
        if "t0" in out:
            out["mem"].append((time.monotonic() - out["t0"], rss_mb()))

    def finish():
        out["wall"] = time.monotonic() - out["t0"]
        out["m1"] = rss_mb()
        link = session.stop_recording()
        out["path"] = str(state["rec"].path)
        out["result"] = link.rec.stop()  # the RecordingResult (stopped already: the same one)
        out["stats"] = session.stats
        app.quit()

    sampler = QtCore.QTimer()
    sampler.timeout.connect(sample)
    sampler.start(30_000)
    QtCore.QTimer.singleShot(500, start_recording)
    app.exec()
    sampler.stop()
    win.shutdown()
    return out


def check_log(path: str, sent: dict) -> dict:
    """The log against what the emulator sent (see the module docstring)."""
    from devices.log import open_recording

    with open_recording(path) as rec:
        check = rec.integrity()
        parts = [b for b, _t in rec.blocks()]
        events = rec.events
    got = parts[0].concatenate(parts) if parts else None
    seq = got.seq.astype(np.int64)
    dev = got.device_time_us.astype(np.int64)
    crc = np.fromiter((zlib.crc32(r) for r in got.counts.reshape(len(got), -1)), np.uint32, len(got))
    # the log's connections: the device clock starts again at 0 at every reconnect
    conn_log = np.concatenate([[0], np.cumsum(np.diff(dev) < 0)])
    s_conn, s_seq, s_crc = sent["conn"], sent["seq"].astype(np.int64), sent["crc"]
    key_sent = s_conn * (1 << 33) + s_seq
    order = np.argsort(key_sent, kind="stable")
    # the log's first connection is the emulator's connection that holds its first frame
    first_conn = int(s_conn[np.flatnonzero((s_seq == seq[0]) & (s_crc == crc[0]))[0]])
    key_log = (conn_log + first_conn) * (1 << 33) + seq
    pos = np.searchsorted(key_sent[order], key_log)
    found = (pos < len(order)) & (key_sent[order][np.minimum(pos, len(order) - 1)] == key_log)
    idx = order[np.minimum(pos, len(order) - 1)]
    same = found & (s_crc[idx] == crc)
    # what should be there: every frame sent in a connection the log joined, from its first frame to
    # its last; what was sent after the last is what the disconnect (or the end of the run) cut off
    # in the pty and the emulator's FIFO
    expected = before_join = cut = 0
    for c in np.unique(conn_log + first_conn):
        in_c = s_conn == c
        logged = seq[(conn_log + first_conn) == c]
        expected += int(np.count_nonzero(in_c & (s_seq >= logged[0]) & (s_seq <= logged[-1])))
        before_join += int(np.count_nonzero(in_c & (s_seq < logged[0])))
        cut += int(np.count_nonzero(in_c & (s_seq > logged[-1])))
    missing_conns = set(np.unique(s_conn).tolist()) - set(np.unique(conn_log + first_conn).tolist())
    return {"frames": len(got), "matched": int(np.count_nonzero(same)), "foreign": int(np.count_nonzero(~same)),
            "expected": expected, "unexplained": expected - int(np.count_nonzero(same)),
            "before_join": before_join, "cut": cut, "in_order": bool(np.all(np.diff(np.flatnonzero(same)) > 0)),
            "connections": int(conn_log[-1]) + 1, "missing_connections": len(missing_conns),
            "intact": check.intact, "lost_frames": check.lost_frames,
            "states": sum(e.kind == "state" for e in events)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_soak", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds of recording (default 600)")
    args = ap.parse_args([] if argv is None else argv)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="palpate-soak-") as tmp:
        link, sent_path = str(Path(tmp) / "sensor"), str(Path(tmp) / "sent.npz")
        ctx = mp.get_context("fork")
        ready, stop = ctx.Event(), ctx.Event()
        proc = ctx.Process(target=_emulate, args=(link, sent_path, ready, stop), daemon=True)
        proc.start()
        try:
            ready.wait(30)
            win = run_window(link, args.duration, Path(tmp))
        finally:
            stop.set()
            proc.join(60)
        sent = dict(np.load(sent_path))
        res = check_log(win["path"], sent)
    t = np.array(win["map_times"])
    t = t[(t >= win["t0"]) & (t <= win["t0"] + win["wall"])]
    gaps = np.diff(t) * 1000 if len(t) > 1 else np.array([0.0])
    rel = (t[:-1] - float(sent["started"])) if len(t) > 1 else np.array([0.0])
    # outside the fault windows: 2.5 s from each disconnect (1 s down, the source's backoff, the
    # first HELLO) and 1 s from each stall (0.5 s silent, then the source's recovery)
    quiet = ~(((rel % 30.0) < 2.5) | ((rel % 17.0) < 1.0))
    worst_quiet = float(gaps[quiet].max()) if quiet.any() else float("nan")
    stats = win["stats"]
    print(f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on "
          f"{os.cpu_count()} cores; platform {win['platform']}; "
          f"faults {', '.join(FAULTS)}; recorded {win['wall']:.0f} s")
    print(f"soak frames: log {res['frames']} of {res['expected']} the emulator wrote to the pty intact in the "
          f"connections it joined (ratio {res['matched'] / max(res['expected'], 1):.5f}); it wrote "
          f"{len(sent['seq'])} intact frames in all, generated {int(sent['frames_generated'])}")
    print(f"soak losses: unexplained {res['unexplained']} (goal 0); sent before the source rejoined a "
          f"connection {res['before_join']}, after its last frame (cut off by the disconnect or the "
          f"end of the run) {res['cut']}; emulator FIFO lost {int(sent['fifo_lost'])} packets the host did "
          f"not read in time (never on the pty); recorder blocks dropped {win['result'].dropped_blocks}; "
          f"frames in the log that the emulator did not send {res['foreign']} (goal 0); in order "
          f"{res['in_order']}; connections {res['connections']} (none missed: {res['missing_connections'] == 0})")
    print(f"soak source counters: corrupt {stats.corrupt}, dropped {stats.dropped}, reconnects "
          f"{stats.reconnects}, skipped before HELLO {stats.skipped_before_hello}; log intact "
          f"{res['intact']}, lost {res['lost_frames']}, state events {res['states']}")
    print(f"soak maps: {len(t)} drawn, worst gap between maps {gaps.max():.0f} ms overall, "
          f"{worst_quiet:.0f} ms outside the fault windows (ratio {worst_quiet / 25.0:.1f} vs the 25 ms hop)")
    print(f"soak memory: {win['m1'] - win['m0']:+.1f} MB over {win['wall']:.0f} s (RSS samples s:MB "
          + ", ".join(f"{s:.0f}:{m:.0f}" for s, m in win["mem"]) + ")")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
