"""The window's "Serve to 3D Slicer" setting: off by default, says so when on, read by a client
written apart (tests/igtl/igtl_client.py), beside LSL."""

from __future__ import annotations

import socket
import time

from app.backend import Backend
from tests.igtl.igtl_client import parse_stream, read_image


def _images(port: int, n: int, qtbot) -> list:
    """The first ``n`` IMAGE messages a client on ``port`` receives, the window running meanwhile."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.setblocking(False)
    data = b""

    def enough() -> bool:
        nonlocal data
        try:
            data += sock.recv(1 << 16)
        except BlockingIOError:
            pass
        return sum(m.type_name == "IMAGE" for m in parse_stream(data)[0]) >= n

    try:
        qtbot.waitUntil(enough, timeout=15000)
    finally:
        sock.close()
    return [m for m in parse_stream(data)[0] if m.type_name == "IMAGE"]


def test_serve_igtl_in_the_real_window(make_window, qtbot, tmp_path):
    backend = Backend(record_dir=tmp_path, seed=3)
    backend.igtl_port = 0  # any free port: other runs on this machine may hold 18944
    w = make_window(backend, source="sim:liver-with-tumour")
    assert w.parameters["serve_igtl"] is False  # off by default
    assert w.session.publisher is None
    assert "OpenIGTLink" not in w.status.text()
    w.settings_form.widgets["serve_igtl"].click()  # what a person does
    qtbot.waitUntil(lambda: "serving OpenIGTLink on 127.0.0.1:" in w.status.text(), timeout=3000)
    server = w.session.publisher.members["igtl"]
    assert server.host == "127.0.0.1" and "no authentication" in w.status.text()
    images = _images(server.port, 10, qtbot)
    w.grab_composite().save(str(tmp_path / "window-igtl.png"))  # the status line, as a person sees it
    assert read_image(images[-1].body).values.shape == (1, 16, 8)
    # LSL as well: both at once, each says so; off again, the other stays
    w.settings_form.widgets["publish_lsl"].click()
    qtbot.waitUntil(lambda: "publishing on LSL" in w.status.text(), timeout=3000)
    assert "serving OpenIGTLink" in w.status.text()
    assert len(_images(server.port, 5, qtbot)) >= 5
    w.settings_form.widgets["serve_igtl"].click()
    qtbot.waitUntil(lambda: "OpenIGTLink" not in w.status.text(), timeout=3000)
    assert "publishing on LSL" in w.status.text()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5 and server.io_thread.is_alive():
        time.sleep(0.05)
    assert not server.io_thread.is_alive()  # the server closed with its setting
    w.settings_form.widgets["publish_lsl"].click()
    assert w.session.publisher is None


def test_a_port_in_use_is_one_line_in_the_status_bar(make_window, qtbot, tmp_path, monkeypatch):
    monkeypatch.delenv("PALPATE_RAISE_GUI_ERRORS")  # shown, as a person sees it, not raised
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    backend = Backend(record_dir=tmp_path, seed=3)
    backend.igtl_port = holder.getsockname()[1]
    try:
        w = make_window(backend, source="sim:liver-with-tumour")
        w.settings_form.widgets["serve_igtl"].click()
        assert f"cannot listen on 127.0.0.1:{backend.igtl_port}" in w.last_error
        assert "cannot listen" in w.statusBar().currentMessage()
        assert w.session.publisher is None and "OpenIGTLink" not in w.status.text()
    finally:
        holder.close()
