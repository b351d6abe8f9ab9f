"""Soak: a trial day. Two ways, both printing what they lost, what they kept and how memory went.

- ``--hours H``: hours compressed into minutes where time can be simulated
  (``benchmarks/soak_day.py``): the headless session with a recording restarted every 20
  simulated minutes, LSL outlets, setting changes, reconnects, stalls and lost frames on the
  sensor's own clock;
- ``--duration S`` (default 600; an hour is 3600): real time, the real window on an emulator
  with faults over a pty, recording, publishing on LSL, the overforce threshold changed every
  minute; the log checked against what the emulator sent.

Run under Xvfb (as the tests do):
  QT_QPA_PLATFORM=xcb xvfb-run -a -s "-screen 0 1280x1024x24" python -m benchmarks.bench_soak
(``python -m benchmarks.run soak`` runs the default.)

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
RESTART_EVERY_S = 600.0  # the real soak's recording is restarted this often (--restart-every)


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




def run_window(link: str, duration_s: float, record_dir: Path, restart_every_s: float = RESTART_EVERY_S,
               trim: bool = False) -> dict:
    from PySide6 import QtCore

    from app.backend import Backend
    from app.qtapp import application, choose_platform, make_settings
    from app.window import MainWindow
    from benchmarks.soak_day import _rss_parts

    os.environ["PALPATE_SETTINGS"] = str(record_dir / "settings.ini")
    platform = choose_platform(headless=True)
    app = application()
    backend = Backend(record_dir=record_dir)
    win = MainWindow(backend, make_settings(), source_spec=f"serial:{link}", audio=False)
    win.show()
    session = win.session
    out: dict = {"platform": platform, "map_times": [], "mem": [], "trimmed": []}
    take = session._take

    def counting_take(*args):
        got = take(*args)
        if got:
            out["map_times"].append(time.monotonic())
        return got
    session._take = counting_take
    out["paths"], out["results"] = [], []
    win.parameters.set("publish_lsl", True)  # a trial publishes on LSL beside its recording

    def start_recording():
        if session.info is None:  # no HELLO yet: try again shortly
            QtCore.QTimer.singleShot(100, start_recording)
            return
        win.monitor.logic.set_recording(True)
        out["paths"].append(str(session.recorder.path))
        if "t0" not in out:
            out["t0"] = time.monotonic()
            out["m0"] = rss_mb()
            QtCore.QTimer.singleShot(int(duration_s * 1000), finish)

    def restart_recording():  # Record pressed off and on again: a new log, the join said in it
        if session.recorder is not None:
            sample("before restart")
            win.monitor.logic.set_recording(False)
            out["results"].append(session.last_recording)
            start_recording()
            sample("after restart")

    def change_threshold():  # the overforce setting changed from the window: an event in the log
        now = win.parameters["overforce_threshold_n"]
        win.parameters.set("overforce_threshold_n", 5.0 if now == 12.0 else 12.0)

    def sample(when: str = ""):
        if "t0" in out:
            t = time.monotonic() - out["t0"]
            out["mem"].append((t, rss_mb()))
            if trim:  # the heap's resident size once glibc has returned the free pages it holds
                parts = _rss_parts(trim=True)
                out["trimmed"].append((t, parts["RssAnon"], parts["Trimmed"], when))

    def finish():
        out["wall"] = time.monotonic() - out["t0"]
        out["m1"] = rss_mb()
        win.monitor.logic.set_recording(False)
        out["results"].append(session.last_recording)
        out["stats"] = session.stats
        out["raised"] = session.alerts_raised
        app.quit()

    timers = []
    for every_ms, fn in ((30_000, sample), (restart_every_s * 1000, restart_recording),
                         (60_000, change_threshold)):
        t = QtCore.QTimer()
        t.timeout.connect(fn)
        t.start(int(every_ms))
        timers.append(t)
    QtCore.QTimer.singleShot(500, start_recording)
    app.exec()
    for t in timers:
        t.stop()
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
    not_recorded = sum(int(e.data.get("frames_not_recorded", 0)) for e in events if e.kind == "recording")
    return {"frames": len(got), "matched": int(np.count_nonzero(same)), "foreign": int(np.count_nonzero(~same)),
            "not_recorded": not_recorded,
            "expected": expected, "unexplained": expected - int(np.count_nonzero(same)),
            "before_join": before_join, "cut": cut, "in_order": bool(np.all(np.diff(np.flatnonzero(same)) > 0)),
            "conns": set(np.unique(conn_log + first_conn).tolist()),
            "intact": check.intact, "lost_frames": check.lost_frames,
            "states": sum(e.kind == "state" for e in events)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_soak", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds of recording (default 600)")
    ap.add_argument("--restart-every", type=float, default=RESTART_EVERY_S, metavar="S",
                    help=f"seconds between recording restarts of the real soak (default {RESTART_EVERY_S:g})")
    ap.add_argument("--hours", type=float, default=None,
                    help="simulated hours of a compressed trial day instead (the headless session)")
    ap.add_argument("--trim", action="store_true",
                    help="each memory sample also after malloc_trim(0), to tell memory the C allocator holds "
                         "free from memory in use (the window's run also samples just before and after each "
                         "recording restart)")
    args = ap.parse_args([] if argv is None else argv)
    if args.hours is not None:
        return compressed_day(args.hours, trim=args.trim)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="palpate-soak-") as tmp:
        link, sent_path = str(Path(tmp) / "sensor"), str(Path(tmp) / "sent.npz")
        ctx = mp.get_context("fork")
        ready, stop = ctx.Event(), ctx.Event()
        proc = ctx.Process(target=_emulate, args=(link, sent_path, ready, stop), daemon=True)
        proc.start()
        try:
            ready.wait(30)
            win = run_window(link, args.duration, Path(tmp), args.restart_every, trim=args.trim)
        finally:
            stop.set()
            proc.join(60)
        sent = dict(np.load(sent_path))
        checks = [check_log(p, sent) for p in win["paths"]]
    res = {k: sum(c[k] for c in checks) for k in ("frames", "matched", "foreign", "expected", "unexplained",
                                                   "before_join", "cut", "lost_frames", "states")}
    # the emulator's connections the logs joined, together (one may span a restart of the recording)
    joined = set().union(*(c["conns"] for c in checks))
    res["connections"] = len(joined)
    res["missing_connections"] = len(set(np.unique(sent["conn"]).tolist()) - joined)
    res["intact"] = all(c["intact"] for c in checks)
    res["in_order"] = all(c["in_order"] for c in checks)
    # a frame between two logs is "after the last" of one and "before the first" of the next:
    # the ends of the run are the first log's and the last's, the joins what the logs say
    res["before_join"], res["cut"] = checks[0]["before_join"], checks[-1]["cut"]
    res["between"] = sum(c["not_recorded"] for c in checks)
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
          f"{len(sent['seq'])} intact frames in all, generated {int(sent['frames_generated'])}; between the "
          f"{len(win['paths'])} logs the session read {res['between']} frames that their recording events "
          "count as not recorded")
    print(f"soak losses: unexplained {res['unexplained']} (goal 0); sent before the source rejoined a "
          f"connection {res['before_join']}, after its last frame (cut off by the disconnect or the "
          f"end of the run) {res['cut']}; emulator FIFO lost {int(sent['fifo_lost'])} packets the host did "
          f"not read in time (never on the pty); recorder blocks dropped "
          f"{sum(r.dropped_blocks for r in win['results'])} in {len(win['paths'])} logs; "
          f"frames in the log that the emulator did not send {res['foreign']} (goal 0); in order "
          f"{res['in_order']}; connections {res['connections']} (none missed: {res['missing_connections'] == 0})")
    print(f"soak source counters: corrupt {stats.corrupt}, dropped {stats.dropped}, reconnects "
          f"{stats.reconnects}, skipped before HELLO {stats.skipped_before_hello}; log intact "
          f"{res['intact']}, lost {res['lost_frames']}, state events {res['states']}")
    print(f"soak maps: {len(t)} drawn, worst gap between maps {gaps.max():.0f} ms overall, "
          f"{worst_quiet:.0f} ms outside the fault windows (ratio {worst_quiet / 25.0:.1f} vs the 25 ms hop)")
    mem = np.array(win["mem"]) if win["mem"] else np.zeros((0, 2))
    after = mem[mem[:, 0] >= 0.1 * win["wall"]] if len(mem) else mem
    slope = np.polyfit(after[:, 0] / 3600, after[:, 1], 1)[0] if len(after) > 1 else float("nan")
    print(f"soak memory: {win['m1'] - win['m0']:+.1f} MB over {win['wall']:.0f} s, slope after the first "
          f"tenth {slope:+.2f} MB per hour (RSS samples s:MB "
          + ", ".join(f"{s:.0f}:{m:.0f}" for s, m in win["mem"]) + f"); alerts raised {win['raised']}")
    if win["trimmed"]:
        print("soak memory, anonymous RSS before -> after malloc_trim(0) (s:MB, b/a = before/after a restart): "
              + ", ".join(f"{s:.0f}{'b' if w == 'before restart' else 'a' if w else ''}:{a:.0f}->{t:.0f}"
                          for s, a, t, w in win["trimmed"]))
        tr = [(s / 3600.0, t) for s, _a, t, w in win["trimmed"] if s >= 0.1 * win["wall"]]
        if len(tr) > 1:
            tt, mm = np.array(tr).T
            print(f"soak memory slope after the first tenth, trimmed: {np.polyfit(tt, mm, 1)[0]:+.2f} MB per hour")
    return 0


def compressed_day(hours: float, **parts) -> int:
    """``--hours``: the compressed trial day (benchmarks/soak_day.py), printed."""
    from benchmarks.soak_day import run_day, slope_mb_per_hour

    os.environ.setdefault("LSLAPICFG", str(ROOT / ".ci" / "lsl-loopback.cfg"))
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="palpate-soak-day-") as tmp:
        r = run_day(hours, Path(tmp), **parts)
    st = r["stats"]
    unexplained = r["made"] - r["lost"] - r["accounted"] - r["before_first_recording"]
    print(f"soak day: {r['hours']:.2f} simulated hours in {r['wall_s'] / 60:.1f} min "
          f"({r['hours'] * 3600 / r['wall_s']:.0f}x real time); load average {load0:.1f} -> "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"soak day frames: the sensor made {r['made']}, faults took {r['lost']} (unplugged, stalled, "
          f"lost on the link; counted: dropped {st.dropped}, reconnects {st.reconnects}); the session "
          f"read {r['read']} (ratio {r['read'] / max(r['made'] - r['lost'], 1):.6f} of what reached it), "
          f"published {r['published']} raw; {r['logs']} logs hold or say they did not record "
          f"{r['accounted']}, {r['before_first_recording']} came before the first (the recorder's queue held at "
          f"most {r['max_queued']} items); unexplained "
          f"{unexplained} (goal 0); every log intact {r['intact']}")
    print("soak day alerts raised per simulated hour: "
          + ", ".join(f"h{h}: {n}" for h, n in sorted(r["raised_by_hour"].items())))
    samples, warm = r["samples"], r["warm_index"]
    print(f"soak day memory: RSS {samples[0][1]:.0f} MB at the start, {samples[warm][1]:.0f} MB after warm-up "
          f"(the first quarter, tracemalloc started), {samples[-1][1]:.0f} MB at the end; slope after warm-up "
          f"{slope_mb_per_hour(samples[warm:]):+.2f} MB per simulated hour "
          f"(samples h:MB anon+file " + ", ".join(f"{h:.1f}:{p['RssAnon']:.0f}+{p['RssFile']:.0f}" for h, _m, _w, p in samples)
          + ")")
    if parts.get("trim"):
        print("soak day memory after malloc_trim(0) (h:MB anon, of it Python's traced): " + ", ".join(
            f"{h:.1f}:{p['Trimmed']:.0f} ({p['Traced']:.0f})" for h, _m, _w, p in samples))
        trimmed = [(h, p["Trimmed"]) for h, _m, _w, p in samples[warm:]]
        print(f"soak day memory slope after warm-up, trimmed: {slope_mb_per_hour(trimmed):+.2f} MB per simulated hour")
    for where, mb in r["growth"]:
        print(f"soak day growth after warm-up (tracemalloc): {mb:+.2f} MB at {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
