"""GUI benchmark: the real window streaming 1 kHz from the device emulator over a pty (16x8 or --rows/--cols).

Prints (not asserts): GUI frame rate, frame-arrival-to-pixels latency p50/p99,
CPU share of the GUI process and its CPU time per map shown, the emulator's CPU share (it runs on
the same cores), memory growth over the run. The baseline, run
side by side in the same process first, is the same serial source and pipeline
polled at the same tick rate with no window: the ratios say what drawing costs.

Another shape streams from ``palpate emulate --rows R --cols C`` into a window
opened with a device file of that shape (the shipped one with rows and cols
changed), as a user of such an array would run it.

Run under Xvfb (as the tests do):
  QT_QPA_PLATFORM=xcb xvfb-run -a -s "-screen 0 1280x1024x24" python -m benchmarks.bench_gui --duration 600
  ... python -m benchmarks.bench_gui --rows 64 --cols 64 --duration 60
  ... python -m benchmarks.bench_gui --duration 30 --profile 25   (where the GUI thread's time goes)
  ... python -m benchmarks.bench_gui --duration 30 --render-every-map   (a scene new with every map)
The view renders only a map that changes its picture; the emulator's tissue is held in repeated
grasps, so many maps look as the one before (at 64x64 about half, at 16x8 most): the frame rate
counts maps on screen and says how many of them were renders. --render-every-map renders them all,
what a grasp sliding over tissue costs.
(``python -m benchmarks.run gui`` runs it for 120 s, or $PALPATE_BENCH_GUI_S.)
Without a display it falls back to Qt offscreen + VTK offscreen and says so.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of another process so far (nan if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def xvfb_pid() -> int | None:
    """The pid of the X server of $DISPLAY when it is an Xvfb (its CPU is the window's too), else None."""
    display = os.environ.get("DISPLAY", "")
    if not display:
        return None
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if argv and os.path.basename(argv[0]) == b"Xvfb" and display.encode() in argv:
            return int(entry)
    return None


def start_emulator(link: Path, rows: int = 16, cols: int = 8) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", str(link), "--rows", str(rows),
                             "--cols", str(cols), "--rate", "1000"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    for _ in range(100):
        if link.exists():
            return proc
        time.sleep(0.05)
    proc.kill()
    raise RuntimeError(f"emulator did not create {link}: {proc.stderr.read().decode()[-500:]}")


def baseline(link: Path, duration_s: float, tick_s: float, device_file: Path | None) -> dict:
    """Serial source + pipeline polled at the GUI's tick rate, no window."""
    from app.backend import Backend
    from app.session import Session
    backend = Backend(device_file=device_file)
    opened = backend.open(f"serial:{link}")
    s = Session(opened.source, backend.make_pipeline)
    s.start()
    lat: list[float] = []
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:  # warm-up
        s.poll()
        time.sleep(tick_s)
    c0, t0, m0 = cpu_s(), time.monotonic(), rss_mb()
    ticks = 0
    while time.monotonic() - t0 < duration_s:
        if s.poll() and s._last_arrival_s is not None:
            lat.append((time.monotonic() - s._last_arrival_s) * 1e3)
            s._last_arrival_s = None
        ticks += 1
        time.sleep(max(tick_s - 0.001, 0.0))
    wall = time.monotonic() - t0
    out = dict(fps=ticks / wall, cpu=(cpu_s() - c0) / wall, lat=np.array(lat), mem=rss_mb() - m0,
               frames=s.stats.frames, dropped=s.stats.dropped, corrupt=s.stats.corrupt)
    s.stop()
    return out


def gui(link: Path, duration_s: float, settings_path: Path, device_file: Path | None,
        profile: cProfile.Profile | None = None, emulator_pid: int | None = None,
        render_every_map: bool = False) -> dict:
    from PySide6 import QtCore

    os.environ["PALPATE_SETTINGS"] = str(settings_path)
    from app.backend import Backend
    from app.jaw_view import JawView
    from app.qtapp import application, choose_platform, make_settings
    platform = choose_platform(headless=True)
    app = application()
    from app.window import MainWindow
    win = MainWindow(Backend(device_file=device_file), make_settings(), source_spec=f"serial:{link}", audio=False)
    win.show()
    if render_every_map:
        show_map = win.view.show_map

        def show_and_mark(*args, **kwargs):
            show_map(*args, **kwargs)
            win.view.mark_dirty()
        win.view.show_map = show_and_mark
    lat: list[float] = []
    session = win.session
    orig = session.note_rendered

    shown = [0]  # maps on screen: drawn, or looking as the picture on screen (no render needed)

    def note_rendered():
        before = session._last_arrival_s
        orig()
        if before is not None:
            lat.append(session.rates.latency_ms)
            if "t0" in state:
                shown[0] += 1
    session.note_rendered = note_rendered
    render_ms: list[float] = []
    render_cpu_ms: list[float] = []
    view_render = win.view.render

    def timed_render():
        t, c = time.perf_counter(), cpu_s()
        drew = view_render()
        if drew and "t0" in state:
            render_ms.append((time.perf_counter() - t) * 1e3)
            render_cpu_ms.append((cpu_s() - c) * 1e3)
        return drew
    win.view.render = timed_render
    maps_seen = [0]
    take = session._take

    def counting_take(maps, *rest):
        got = take(maps, *rest)
        if got and "t0" in state:
            maps_seen[0] += 1 if not isinstance(maps, list) else len(maps)
        return got
    session._take = counting_take
    state: dict = {}
    x_pid = xvfb_pid()
    mem_samples: list[tuple[float, float]] = []

    def warm():
        state.update(c0=cpu_s(), t0=time.monotonic(), r0=JawView.renders, m0=rss_mb(),
                     e0=process_cpu_s(emulator_pid) if emulator_pid else float("nan"),
                     x0=process_cpu_s(x_pid) if x_pid else float("nan"))
        lat.clear()
        if profile is not None:
            profile.enable()

    def sample():
        if "t0" in state:
            mem_samples.append((time.monotonic() - state["t0"], rss_mb()))

    def finish():
        if profile is not None:
            profile.disable()
        wall = time.monotonic() - state["t0"]
        state.update(fps=shown[0] / wall, renders=(JawView.renders - state["r0"]) / wall, cpu=(cpu_s() - state["c0"]) / wall,
                     mem=rss_mb() - state["m0"], frames=session.stats.frames, dropped=session.stats.dropped,
                     corrupt=session.stats.corrupt, wall=wall,
                     emulator_cpu=((process_cpu_s(emulator_pid) - state["e0"]) / wall if emulator_pid
                                   else float("nan")),
                     xvfb_cpu=(process_cpu_s(x_pid) - state["x0"]) / wall if x_pid else float("nan"))
        app.quit()

    sampler = QtCore.QTimer()
    sampler.timeout.connect(sample)
    sampler.start(10_000)
    QtCore.QTimer.singleShot(3000, warm)
    QtCore.QTimer.singleShot(int(3000 + duration_s * 1000), finish)
    app.exec()
    sampler.stop()
    win.shutdown()
    state.update(lat=np.array(lat), platform=platform, mem_samples=mem_samples,
                 render_ms=np.array(render_ms), render_cpu_ms=np.array(render_cpu_ms), maps=maps_seen[0],
                 map_rate=maps_seen[0] / state["wall"])
    return state


def main(argv: list[str] | None = None) -> int:
    """``argv`` None (benchmarks.run) means the defaults, not the runner's own arguments."""
    ap = argparse.ArgumentParser(prog="bench_gui", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=float(os.environ.get("PALPATE_BENCH_GUI_S", 120)),
                    help="GUI run in seconds (default 120 or $PALPATE_BENCH_GUI_S; the goal is 600)")
    ap.add_argument("--baseline-duration", type=float, default=30.0, help="baseline run in seconds (default 30)")
    ap.add_argument("--rows", type=int, default=16, help="rows of the emulated array, 1..64 (default 16)")
    ap.add_argument("--cols", type=int, default=8, help="columns of the emulated array, 1..64 (default 8)")
    ap.add_argument("--profile", type=int, metavar="N", default=0,
                    help="also profile the GUI thread over the run (cProfile) and print its N costliest "
                         "functions by own time and by cumulative time (profiling slows the window)")
    ap.add_argument("--render-every-map", action="store_true",
                    help="render every new map, also one that looks as the picture on screen (a scene "
                         "that changes with every map: the cost of drawing them all)")
    args = ap.parse_args([] if argv is None else argv)
    profile = cProfile.Profile() if args.profile else None
    with tempfile.TemporaryDirectory() as tmp:
        device_file = None
        if (args.rows, args.cols) != (16, 8):
            from benchmarks.shapes import write_device_file
            device_file = write_device_file(Path(tmp) / f"device-{args.rows}x{args.cols}.toml", args.rows, args.cols)
        link = Path(tmp) / "sensor"
        emu = start_emulator(link, args.rows, args.cols)
        try:
            from app.window import TICK_MS
            base = baseline(link, args.baseline_duration, TICK_MS / 1000.0, device_file)
            emu.terminate()
            emu.wait(10)
            link2 = Path(tmp) / "sensor2"
            emu = start_emulator(link2, args.rows, args.cols)
            res = gui(link2, args.duration, Path(tmp) / "settings.ini", device_file, profile, emu.pid,
                      args.render_every_map)
        finally:
            emu.terminate()
            emu.wait(10)

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else float("nan")

    b50, b99 = pct(base["lat"], 50), pct(base["lat"], 99)
    g50, g99 = pct(res["lat"], 50), pct(res["lat"], 99)
    print(f"platform: {res['platform']} (DISPLAY={os.environ.get('DISPLAY', '')!r}); emulator {args.rows}x{args.cols} at 1000 Hz over a pty; "
          f"GUI run {res['wall']:.0f} s, baseline {args.baseline_duration:.0f} s"
          + ("; every map rendered (--render-every-map)" if args.render_every_map else ""))
    # a map on screen: drawn by a render, or one that looks as the picture already there (the view
    # renders only a map that changes a colour, a height, an outline or the "no data" sheet)
    print(f"gui frame rate: {res['fps']:.1f} fps (ratio {res['fps'] / res['map_rate']:.2f} vs the pipeline's map "
          f"rate {res['map_rate']:.1f}/s; goal >= 30): maps on screen, {res['renders']:.1f} renders/s "
          f"({res['renders'] / max(res['fps'], 1e-9):.2f} of them; the rest looked as the picture on screen)")
    rm = res["render_ms"]
    print(f"pipeline map rate: {res['map_rate']:.1f} maps/s (one per hop); the view draws each new picture once; "
          f"baseline polled {base['fps']:.1f} times/s")
    print(f"jaw render time: mean {rm.mean():.1f} ms, p99 {pct(rm, 99):.1f} ms -> render capacity "
          f"{1000 / rm.mean():.0f} fps (ratio {1000 / rm.mean() / 30:.2f} vs the 30 fps goal)")
    rc = res["render_cpu_ms"]
    if rc.size and res["maps"]:
        # process CPU while Render() runs (the GUI thread and llvmpipe's threads), and the rest of
        # the process's CPU per map (poll, pipeline, panels, Qt): both less at the mercy of other
        # processes than wall time, and their sum is what drawing every map costs when each one is
        # a new picture (a grasp that moves; a held one repeats many pictures at 64x64)
        other = (res["cpu"] * res["wall"] - rc.sum() / 1e3) / res["maps"] * 1e3
        every = (rc.mean() + other) * res["map_rate"] / 10
        print(f"jaw render cpu: mean {rc.mean():.1f} ms per render; the rest of the process {other:.1f} ms per map "
              f"-> {every:.0f} % of one core to draw all {res['map_rate']:.1f} maps/s were each a new picture")
    print(f"arrival-to-pixels latency p50: {g50:.1f} ms (ratio {g50 / b50:.2f} vs baseline arrival-to-map {b50:.1f} ms)")
    print(f"arrival-to-pixels latency p99: {g99:.1f} ms (ratio {g99 / b99:.2f} vs baseline {b99:.1f} ms; goal <= 50)")
    print(f"gui cpu share: {100 * res['cpu']:.1f} % of one core (ratio {res['cpu'] / base['cpu']:.2f} vs baseline "
          f"{100 * base['cpu']:.1f} %)")
    # the emulator stands in for the sensor but runs on the same cores: what it takes, the window cannot
    print(f"emulator cpu share: {100 * res['emulator_cpu']:.1f} % of one core during the GUI run (another "
          f"process on the same {os.cpu_count()} cores; a real sensor takes none); Xvfb "
          f"{100 * res['xvfb_cpu']:.1f} % (the X server draws what the window puts on screen; nan: not an Xvfb)")
    offered = res["map_rate"] * res["wall"]
    print(f"maps drawn: {res['fps'] * res['wall']:.0f} of {offered:.0f} offered (ratio {res['fps'] / res['map_rate']:.3f}; "
          f"goal >= 0.98 at 64x64), p99 latency {g99:.1f} ms (ratio {g99 / 50:.2f} vs the 50 ms goal); window cpu "
          f"{100 * res['cpu']:.1f} %, emulator {100 * res['emulator_cpu']:.1f} %, Xvfb {100 * res['xvfb_cpu']:.1f} % "
          f"of a core; load average {os.getloadavg()[0]:.2f}")
    if res["fps"] > 0:
        # CPU time is less at the mercy of other processes than wall time: what drawing every
        # map would cost on this machine were it not shared (all the process's CPU per map shown)
        per_map = res["cpu"] / res["fps"]
        print(f"gui cpu per map shown: {1e3 * per_map:.1f} ms -> {100 * per_map * res['map_rate']:.0f} % of one "
              f"core to draw all {res['map_rate']:.1f} maps/s (ratio {per_map * res['map_rate'] / base['cpu']:.2f} "
              f"vs baseline {100 * base['cpu']:.1f} %; goal <= 60 % at 16x8)")
    print(f"gui memory growth: {res['mem']:.1f} MB over {res['wall']:.0f} s (baseline {base['mem']:.1f} MB over "
          f"{args.baseline_duration:.0f} s; goal < 20 MB over 600 s)")
    if res["mem_samples"]:
        print("gui rss samples (s, MB): " + ", ".join(f"{t:.0f}:{m:.0f}" for t, m in res["mem_samples"]))
    print(f"frames: gui {res['frames']} (dropped {res['dropped']}, corrupt {res['corrupt']}); baseline "
          f"{base['frames']} (dropped {base['dropped']}, corrupt {base['corrupt']})")
    if profile is not None:
        for order in ("tottime", "cumulative"):
            out = io.StringIO()
            pstats.Stats(profile, stream=out).strip_dirs().sort_stats(order).print_stats(args.profile)
            print(f"GUI thread profile by {order}:\n" + out.getvalue().split("\n\n", 1)[-1].rstrip())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
