"""Arrays of any shape end to end, as a user of one runs them: emulate, record, info, analyze, replay, draw.

The emulator streams over a real pty, ``palpate record`` writes the log with a
device file of that shape, ``info`` and ``analyze`` read it back, and the
window replays it: the jaw view must draw that shape (3D glyphs up to 512
taxels, the face image beyond) with each corner taxel in its map's colour at
the place the view says the taxel is. The largest array runs at 250 Hz here
(4 MB/s); its 1 kHz rate over a pty is `python -m benchmarks.run link`'s and
bench_gui's (a loaded test machine may not move 16 MB/s; see docs/protocol.md).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.backend import Backend
from app.window import image_array
from benchmarks.shapes import write_device_file

ROOT = Path(__file__).resolve().parents[2]


def palpate(*args, timeout=120):
    proc = subprocess.run([sys.executable, "-m", "app", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def record_emulated(tmp_path: Path, rows: int, cols: int, rate_hz: float) -> Path:
    """``palpate emulate`` of that shape recorded for 1.5 s by ``palpate record`` with a device file of it."""
    device_file = write_device_file(tmp_path / "device.toml", rows, cols, rate_hz)
    link, log = tmp_path / "sensor", tmp_path / "shape.mcap"
    emu = subprocess.Popen([sys.executable, "-m", "app", "emulate", "--link", str(link), "--rows", str(rows),
                            "--cols", str(cols), "--rate", str(rate_hz)], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # its second line says it streams: building the simulated tissue of a large array takes
        # seconds, and the record's 1.5 s must be of a streaming sensor
        assert emu.stdout.readline().startswith("palpate emulate: "), emu.communicate()
        assert emu.stdout.readline().startswith("palpate emulate: streaming"), emu.communicate()
        assert os.path.islink(link)
        rec = palpate("record", "--port", link, "--duration", "1.5", "--device-file", device_file,
                      "--out", log, timeout=180)
        # the device file describes this sensor (the shipped calibration was made for another: one line)
        assert not [w for w in rec.stderr.lower().splitlines() if "warning" in w and "warning: calibration" not in w], \
            rec.stderr
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.wait(10)
    return log


@pytest.mark.parametrize("rows, cols, rate_hz", [(1, 1, 1000.0), (5, 3, 1000.0), (64, 64, 250.0)])
def test_a_shape_records_reads_back_replays_and_draws(make_window, qtbot, tmp_path, rows, cols, rate_hz):
    log = record_emulated(tmp_path, rows, cols, rate_hz)

    info = json.loads(palpate("info", log, "--json").stdout)
    assert (info["rows"], info["cols"]) == (rows, cols)
    assert info["device"]["sample_rate_hz"] == rate_hz
    assert info["intact"] and info["corrupt"] == 0
    # what arrived in 1.5 s, all of it written (a loaded machine may drop some on the link: the link's
    # own tests and benchmark count those; here they must be counted, not lost silently)
    assert info["frames"] + info["dropped"] >= 1.4 * rate_hz, info
    assert info["frames"] == info["written_frames"]

    analysis = json.loads(palpate("analyze", log, "--json").stdout)
    assert analysis["maps"] > 0
    assert sorted((t["row"], t["col"]) for t in analysis["taxels"]) == [(r, c) for r in range(rows)
                                                                         for c in range(cols)]

    w = make_window(Backend(record_dir=tmp_path / "recordings"), source=f"log:{log}")
    assert w.mode == "review"
    w.resize(1280, 800)
    w.view.set_camera("top")
    w.review.loop.setChecked(True)  # the log is short: the picture is taken while it plays
    if not w.review.logic.replay.playing:
        w.review.logic.play(True)
    qtbot.waitUntil(lambda: w.session is not None and w.session.latest is not None and w.view._map is not None
                    and not w.view.no_data_shown, timeout=15000)
    img = image_array(w.view.grab_image())
    drawn = w.view._map  # the map that picture shows (grab_image renders it, nothing runs in between)
    assert (drawn.info.rows, drawn.info.cols) == (rows, cols)
    rgb = w.view._colours.taxel_rgb(drawn, len(w.view.class_names)).astype(int)
    ratio = w.view.vtk_widget.devicePixelRatioF()
    for r, c in {(0, 0), (0, cols - 1), (rows - 1, 0), (rows - 1, cols - 1)}:
        p = w.view.taxel_display_position(r, c)
        px = img[int(p.y() * ratio), int(p.x() * ratio)].astype(int)
        assert np.abs(px - rgb[r * cols + c]).max() < 60, ((r, c), px, rgb[r * cols + c])
