"""The source kinds are one registry; the Monitor picks from every live kind it offers, each source
with its own device file (real boards on a pty, another program's LSL stream, the real window)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pylsl
import pytest
from PySide6 import QtCore

from app import sources
from app.backend import Backend
from app.modes.monitor import monitor_spec
from app.sources import KINDS, SOURCE_KINDS, SourceKind, parse_source_spec
from devices.errors import InvalidValueError
from devices.types import SourceState
from tests import board_emulator as board

ROOT = Path(__file__).resolve().parents[2]


def test_every_kind_parses_and_an_unknown_one_names_them_all():
    for kind in SOURCE_KINDS:
        assert parse_source_spec(f"{kind.name}:x") == (kind, "x")
    for bad in ("tcp:1.2.3.4", "sim:", "nothing", ":x"):
        with pytest.raises(InvalidValueError) as err:
            parse_source_spec(bad)
        assert all(f"{kind.name}:" in str(err.value) for kind in SOURCE_KINDS), err.value
        assert "\n" not in str(err.value)


def test_the_window_commands_help_lists_every_kind_from_the_registry():
    for command in ("gui", "screenshot"):
        out = subprocess.run([sys.executable, "-m", "app", command, "--help"], capture_output=True, text=True,
                             cwd=ROOT, timeout=60).stdout
        flat = " ".join(out.split())
        for kind in SOURCE_KINDS:
            assert f"{kind.spec}: {kind.summary}" in flat, (command, kind.name)


def test_an_option_a_kind_does_not_take_is_one_line():
    backend = Backend(seed=1)
    with pytest.raises(InvalidValueError, match="--baudrate does not apply to sim: sources"):
        backend.open("sim:liver-with-tumour", baudrate=9600)
    with pytest.raises(InvalidValueError, match="--device-file does not apply to log:"):
        backend.open("log:whatever.mcap", device_file=Path("x.toml"))


EXTRA_KIND = '''
from app.backend import Opened
from app.sources import KINDS, Offer
from tests.app.fakes import FakeSource


def open(backend, target, *, device_file=None):
    return Opened(KINDS["echo"], FakeSource(), f"echo {target}", files=backend.files_for(device_file))


def offers(backend):
    return [Offer("echo:one", "echo one", "a kind added in one module and one entry")]
'''


def test_a_new_kind_is_one_module_and_one_entry(tmp_path, monkeypatch):
    (tmp_path / "echo_kind.py").write_text(EXTRA_KIND)
    monkeypatch.syspath_prepend(str(tmp_path))
    echo = SourceKind("echo", "WORD", "monitor", "a test kind", "echo_kind")
    monkeypatch.setattr(sources, "SOURCE_KINDS", (*SOURCE_KINDS, echo))
    monkeypatch.setitem(KINDS, "echo", echo)
    monkeypatch.setattr(Backend, "list_ports", lambda self: [])
    backend = Backend(seed=1)
    opened = backend.open("echo:hello")
    assert opened.kind is echo and opened.label == "echo hello" and opened.kind.mode == "monitor"
    assert [o.spec for o in backend.offers() if o.spec.startswith("echo:")] == ["echo:one"]
    assert monitor_spec("echo:hello") == "echo:hello"


def test_the_monitor_opens_live_kinds_and_says_where_the_others_open():
    assert monitor_spec("/dev/ttyACM0") == "serial:/dev/ttyACM0"
    assert monitor_spec(" lsl:rig ") == "lsl:rig"
    with pytest.raises(InvalidValueError, match="log: opens in review mode"):
        monitor_spec("log:trial.mcap")
    with pytest.raises(InvalidValueError, match="no source"):
        monitor_spec("  ")


def test_the_monitor_lists_offers_and_remembers_a_device_file_per_source(make_window, fake_backend, qtbot,
                                                                         tmp_path, settings):
    device = tmp_path / "rig.toml"
    device.write_text(board.device_file_text(16, 8, 2, 1000.0, ""))
    w = make_window(fake_backend, mode="monitor")
    panel = w.monitor
    qtbot.waitUntil(lambda: panel.port.count() == 2, timeout=5000)
    assert [panel.port.itemData(i) for i in range(2)] == ["serial:/dev/ttyFAKE0", "lsl:fake-stream"]
    assert "1 serial port(s) and 1 LSL stream(s)" in panel.scan_label.text()
    panel.port.setCurrentIndex(1)  # the LSL stream, picked from the list
    panel.device_file.setText(str(device))
    qtbot.mouseClick(panel.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    assert not w.last_error
    assert fake_backend.opened[-1].kind is KINDS["lsl"] and fake_backend.device_files[-1] == device
    qtbot.mouseClick(panel.disconnect_btn, QtCore.Qt.MouseButton.LeftButton)
    panel.port.setCurrentIndex(0)  # the port has no device file of its own
    assert panel.device_file.text() == ""
    qtbot.mouseClick(panel.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    assert fake_backend.opened[-1].kind is KINDS["serial"] and fake_backend.device_files[-1] is None
    panel.port.setCurrentIndex(1)  # back to the stream: its device file comes back with it
    assert panel.device_file.text() == str(device)


def test_a_device_file_that_is_not_there_is_one_line_in_the_window(make_window, fake_backend, qtbot,
                                                                    tmp_path, monkeypatch):
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")
    w = make_window(fake_backend, mode="monitor")
    w.monitor.port.setEditText("/dev/ttyFAKE0")
    w.monitor.device_file.setText(str(tmp_path / "missing.toml"))
    qtbot.mouseClick(w.monitor.connect_btn, QtCore.Qt.MouseButton.LeftButton)
    assert "missing.toml: no such file" in w.last_error and "\n" not in w.last_error
    assert w.session is None and fake_backend.opened == []


def _foreign_outlet(name: str, n_values: int, rate: float, stop: threading.Event) -> None:
    """Another program's stream: type Pressure, no desc/palpate, plain pylsl."""
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "Pressure", n_values, rate, "float32", f"rig-{name}"))
    k, t0 = 0, time.monotonic()
    while not stop.is_set():
        due = int((time.monotonic() - t0) * rate)
        if due > k:
            outlet.push_chunk([(np.arange(n_values) + i % 50).astype(float).tolist() for i in range(k, due)])
            k = due
        time.sleep(0.005)


def test_the_real_window_picks_another_programs_lsl_stream_and_reads_it_with_its_device_file(
        make_window, qtbot, tmp_path, stream_name):
    device = tmp_path / "rig.toml"
    device.write_text(board.device_file_text(2, 3, 2, 100.0, '[wire]\nformat = "text"\nscale = 10.0\n'))
    stop = threading.Event()
    outlet = threading.Thread(target=_foreign_outlet, args=(stream_name, 12, 100.0, stop), daemon=True)
    outlet.start()
    try:
        w = make_window(Backend(record_dir=tmp_path, seed=3), mode="monitor")
        panel = w.monitor
        spec = f"lsl:{stream_name}"

        def listed() -> bool:
            if panel.port.findData(spec) >= 0:
                return True
            if not panel.logic.scanning():
                panel.refresh_ports()
            return False
        qtbot.waitUntil(listed, timeout=20000)
        index = panel.port.findData(spec)
        assert "type Pressure, 12 channels at 100 Hz" in panel.port.itemData(index, QtCore.Qt.ItemDataRole.ToolTipRole)
        panel.port.setCurrentIndex(index)
        panel.device_file.setText(str(device))
        qtbot.mouseClick(panel.connect_btn, QtCore.Qt.MouseButton.LeftButton)
        assert not w.last_error
        qtbot.waitUntil(lambda: w.session is not None and w.session.state is SourceState.STREAMING,
                        timeout=20000)
        info = w.session.info
        assert (info.rows, info.cols, info.films, info.sample_rate_hz) == (2, 3, 2, 100.0)
        assert w.session.files.device.path == str(device)
        assert f"connected to LSL {stream_name} (read with rig.toml)" in panel.info.text()
        w.grab_composite().save(str(tmp_path / "monitor-lsl.png"))
    finally:
        stop.set()
        outlet.join(5)


def test_the_real_window_reads_a_text_board_on_a_pty_with_the_device_file_chosen_for_it(
        make_window, qtbot, tmp_path):
    device = tmp_path / "csv-board.toml"
    device.write_text(board.device_file_text(4, 4, 2, 200.0, '[wire]\nformat = "text"\ndelimiter = ","\n'))
    link = str(tmp_path / "board")
    with board.Board(link, "csv_line", 32, 200.0):
        w = make_window(Backend(record_dir=tmp_path, seed=3), mode="monitor")
        panel = w.monitor
        panel.port.setEditText(link)  # an emulator's link is typed: ptys are not listed
        panel.device_file.setText(str(device))
        qtbot.mouseClick(panel.connect_btn, QtCore.Qt.MouseButton.LeftButton)
        assert not w.last_error
        qtbot.waitUntil(lambda: w.session is not None and w.session.state is SourceState.STREAMING,
                        timeout=20000)
        assert (w.session.info.rows, w.session.info.cols) == (4, 4)
        assert w.session.source.stats.corrupt == 0
    assert panel.logic.device_file_for(link) == str(device)
