"""The OpenIGTLink server under clients that vanish, stall or send garbage (in this process,
real maps from the pipeline, clients on loopback)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from app.backend import Backend
from app.igtl_server import IgtlServer
from devices.emulator import SyntheticGenerator, default_info
from devices.igtl import pack_message, string_body
from devices.types import FrameBlock
from tests.igtl.igtl_client import parse_stream, read_image

# a client in its own process that reads whatever comes, until it is killed
READER = ("import socket, sys\n"
          "s = socket.create_connection(('127.0.0.1', int(sys.argv[1])))\n"
          "print('connected', flush=True)\n"
          "while s.recv(65536):\n"
          "    pass\n")


@pytest.fixture(scope="module")
def maps():
    """Real maps: 2 s of the emulator's synthetic tissue through the shipped pipeline."""
    info = default_info()
    n = 2000
    seq = np.arange(n, dtype=np.uint32)
    block = FrameBlock(info, SyntheticGenerator(info, seed=2).generate(n), seq,
                       seq.astype(np.uint64) * 1000, 10.0 + seq / 1000.0)
    out = Backend().make_pipeline(info).process(block)
    assert len(out) > 40 and any(m.live for m in out)
    return out


def _thread_cpu_s(thread) -> float:
    """User + system CPU seconds of one thread of this process (psutil, by its native id)."""
    for t in psutil.Process().threads():
        if t.id == thread.native_id:
            return t.user_time + t.system_time
    raise AssertionError("the server's I/O thread is gone")


def _feed(server, maps, seconds: float, rate_hz: float = 40.0) -> int:
    """Publish maps at the map rate for ``seconds``; how many were published."""
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        server.publish(None, [maps[n % len(maps)]], rate_hz)
        n += 1
        time.sleep(1.0 / rate_hz)
    return n


def _wait(predicate, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_a_client_killed_mid_stream_costs_the_server_nothing(maps):
    lines: list[str] = []
    server = IgtlServer(port=0, log=lines.append)
    client = subprocess.Popen([sys.executable, "-c", READER, str(server.port)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert client.stdout.readline().strip() == "connected"
        assert _wait(lambda: server.stats.clients == 1)
        _feed(server, maps, 1.0)
        assert server.stats.messages_sent > 40  # it was being served
        os.kill(client.pid, signal.SIGKILL)  # mid-stream: no goodbye
        client.wait(10)
        # a spin detector, not a timing: pyigtl's server spins at ~99 % of a core here. Measured
        # while nothing is published (a stalled source: only the vanished socket can wake the
        # thread) and while maps go on (the sends find the socket gone)
        for feeding in (False, True):
            cpu0, t0 = _thread_cpu_s(server.io_thread), time.monotonic()
            if feeding:
                _feed(server, maps, 3.0)
            else:
                time.sleep(3.0)
            cpu = (_thread_cpu_s(server.io_thread) - cpu0) / (time.monotonic() - t0)
            assert cpu < 0.05, f"the I/O thread used {cpu:.1%} of a core after its client vanished"
        assert server.stats.clients == 0 and server.stats.disconnected == 1
        assert server.io_thread.is_alive()
    finally:
        if client.poll() is None:
            client.kill()
        server.close()
    assert not server.io_thread.is_alive()


@pytest.mark.parametrize("garbage", [
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n" + b"\0" * 64,  # a web browser
    b"\x00\x01" + b"\xff" * 12 + b"\0" * 44,  # a type name that is not ASCII
    pack_message("STRING", "x", string_body("y"))[:42] + (2**40).to_bytes(8, "big") + b"\0" * 8,  # absurd size
    os.urandom(4096),
])
def test_garbage_from_a_client_costs_one_line_and_that_client_only(maps, garbage):
    lines: list[str] = []
    server = IgtlServer(port=0, log=lines.append)
    try:
        good = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        bad = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        assert _wait(lambda: server.stats.clients == 2)
        bad.sendall(garbage)
        assert _wait(lambda: server.stats.dropped_bad_input == 1)
        assert bad.recv(65536) == b""  # closed by the server (nothing was published before)
        server.publish(None, maps[:5], 40.0)
        data = b""
        while len(parse_stream(data)[0]) < 10:
            data += good.recv(65536)
        got, _ = parse_stream(data)
        assert [m.type_name for m in got[:2]] == ["IMAGE", "SENSOR"]
        read_image(got[0].body)
        assert len(lines) == 1 and "not OpenIGTLink" in lines[0] and "\n" not in lines[0]
        assert server.stats.clients == 1 and server.io_thread.is_alive()
        good.close()
        bad.close()
    finally:
        server.close()


def test_requests_are_read_and_a_bad_crc_is_not_a_disconnect(maps):
    lines: list[str] = []
    server = IgtlServer(port=0, log=lines.append)
    try:
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        request = pack_message("GET_IMAGE", "PalpateMap", b"")
        corrupt = bytearray(pack_message("STRING", "x", string_body("hello")))
        corrupt[-1] ^= 0xFF
        sock.sendall(request + pack_message("STT_SENSOR", "", b"") + bytes(corrupt))
        assert _wait(lambda: server.stats.clients == 1)
        server.publish(None, maps[:1], 40.0)
        data = b""
        while len(parse_stream(data)[0]) < 2:
            data += sock.recv(65536)
        assert server.stats.dropped_bad_input == 0 and not lines
        sock.close()
    finally:
        server.close()


def test_a_stalled_client_skips_maps_then_is_dropped_and_others_get_everything(maps):
    lines: list[str] = []
    server = IgtlServer(port=0, log=lines.append, queue_limit_bytes=32 * 1024,
                        send_buffer_bytes=4096, stall_drop_s=1.0)
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect(("127.0.0.1", server.port))  # and never reads
    reader = socket.create_connection(("127.0.0.1", server.port), timeout=5)
    try:
        assert _wait(lambda: server.stats.clients == 2)
        received = b""
        published = 0
        for _ in range(40):  # 1200 maps, read by one client only; publish never waits for either
            server.publish(None, maps[:30], 40.0)
            published += 30
            reader.settimeout(0.2)
            try:
                while True:
                    received += reader.recv(1 << 20)
            except TimeoutError:
                pass
        assert server.stats.messages_skipped > 0  # the stalled client's oldest messages
        assert _wait(lambda: server.stats.dropped_stalled == 1, 10.0)
        assert any("read nothing for 1 s" in line for line in lines)
        reader.settimeout(2.0)
        while len([m for m in parse_stream(received)[0] if m.type_name == "IMAGE"]) < published:
            chunk = reader.recv(1 << 20)
            assert chunk, "the reading client was cut off"
            received += chunk
        got, rest = parse_stream(received)
        images = [m for m in got if m.type_name == "IMAGE"]
        assert len(images) == published and rest == b""  # every map, whole, in order
        first = read_image(images[0].body).values[0]
        expect = maps[0].modulus_or_bound_kpa() if maps[0].live else np.full(first.shape, np.nan)
        np.testing.assert_array_equal(first, expect.astype(np.float32))
    finally:
        stalled.close()
        reader.close()
        server.close()
