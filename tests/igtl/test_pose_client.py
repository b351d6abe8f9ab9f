"""Tool poses from an OpenIGTLink server written apart (its own framing and CRC, as PLUS would send)."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import psutil

from devices.igtl.pose_client import IgtlPoseClient
from tests.igtl.igtl_client import crc64_bitwise


def transform_message(name: str, matrix: np.ndarray, unix_s: float = 0.0) -> bytes:
    """A TRANSFORM written from transform.md and header.md alone."""
    body = struct.pack(">12f", *matrix[:3, :3].T.reshape(-1), *matrix[:3, 3])
    stamp = (int(unix_s) << 32) | int((unix_s % 1) * 2**32) if unix_s else 0
    return struct.pack(">H12s20sQQQ", 1, b"TRANSFORM", name.encode(), stamp, len(body),
                       crc64_bitwise(body)) + body


class PoseServer:
    """A one-client-at-a-time server that sends what the test queues."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.accepted = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            self.conn = conn
            self.accepted.set()

    def send(self, data: bytes) -> None:
        self.conn.sendall(data)

    def drop_client(self) -> None:
        self.accepted.clear()
        self.conn.close()

    def close(self) -> None:
        self.listener.close()
        if self.conn is not None:
            self.conn.close()


def _wait(predicate, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not predicate():
        time.sleep(0.02)
    return predicate()


def _pose(k: int) -> np.ndarray:
    a = 0.1 * k
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = (10.0 + k, -20.0, 35.5)
    return m


def test_poses_arrive_stamped_on_the_frames_clock_and_survive_a_server_restart():
    server = PoseServer()
    lines: list[str] = []
    client = IgtlPoseClient("127.0.0.1", server.port, name="ToolToReference", log=lines.append)
    client.start()
    try:
        assert server.accepted.wait(10)
        before = time.monotonic()
        stream = b"".join(transform_message("ToolToReference", _pose(k), 1.7e9 + k) for k in range(5))
        stream += transform_message("StylusToReference", _pose(9))  # another tool: not this one
        server.send(stream[:100])  # in pieces, as TCP may deliver them
        server.send(stream[100:])
        assert _wait(lambda: client.stats.poses == 5 and client.stats.other_messages == 1)
        poses = client.read()
        assert [p.name for p in poses] == ["ToolToReference"] * 5
        for k, p in enumerate(poses):
            np.testing.assert_allclose(p.matrix, _pose(k), atol=1e-5)
            assert before <= p.host_time_s <= time.monotonic()  # time.monotonic(), as frames carry
            assert abs(p.sender_time_s - (1.7e9 + k)) < 1e-6
        # garbage: one line, a reconnect, poses again
        server.accepted.clear()
        server.send(b"\x12\x34" + b"\0" * 56)
        assert _wait(lambda: client.stats.bad == 1)
        assert _wait(lambda: server.accepted.is_set() and client.stats.reconnects == 1, 10)
        assert len(lines) == 1 and "not OpenIGTLink" in lines[0]
        server.send(transform_message("ToolToReference", _pose(7)))
        assert _wait(lambda: client.stats.poses == 6)
        # the server goes away: the client waits without spinning, then reconnects
        server.drop_client()
        cpu0 = _cpu(client)
        time.sleep(2.0)
        assert (_cpu(client) - cpu0) / 2.0 < 0.05
        assert _wait(lambda: server.accepted.is_set(), 10)
        server.send(transform_message("ToolToReference", _pose(8)))
        assert _wait(lambda: client.stats.poses == 7)
        np.testing.assert_allclose(client.read()[-1].matrix, _pose(8), atol=1e-5)
    finally:
        client.stop()
        server.close()
    assert client.io_thread is None


def _cpu(client) -> float:
    for t in psutil.Process().threads():
        if t.id == client._thread.native_id:
            return t.user_time + t.system_time
    raise AssertionError("the pose client's thread is gone")


def test_no_server_is_one_line_and_no_spin():
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))  # a port with nothing listening
    port = holder.getsockname()[1]
    holder.close()
    lines: list[str] = []
    client = IgtlPoseClient("127.0.0.1", port, log=lines.append)
    client.start()
    try:
        time.sleep(0.3)
        cpu0 = _cpu(client)
        time.sleep(2.5)
        assert (_cpu(client) - cpu0) / 2.5 < 0.05
        assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and not client.connected
    finally:
        client.stop()


def test_jaw_angle_from_a_sensor_in_radians_or_degrees_and_a_wrong_unit_skipped():
    from tests.igtl.pose_senders import igtl_message, sensor_radians

    server = PoseServer()
    lines: list[str] = []
    client = IgtlPoseClient("127.0.0.1", server.port, name="ToolToReference", jaw_sensor="Jaw", log=lines.append)
    client.start()
    try:
        assert server.accepted.wait(10)
        degrees = igtl_message("SENSOR", "Jaw", struct.pack(">BBQd", 1, 0, 0, 12.5))  # no unit: degrees
        newtons = igtl_message("SENSOR", "Jaw", struct.pack(">BBQd", 1, 0, ((0x0B << 4) | 1) << 50, 3.0))
        server.send(sensor_radians("Jaw", 0.25) + degrees + newtons + sensor_radians("OtherSensor", 0.1)
                    + sensor_radians("Jaw", 2.0))  # 114.6 degrees: absurd
        assert _wait(lambda: client.stats.poses == 2 and client.stats.bad == 2)
        got = client.read()
        assert [p.matrix for p in got] == [None, None]
        assert abs(got[0].jaw_angle_deg - 0.25 * 180 / np.pi) < 1e-9 and got[1].jaw_angle_deg == 12.5
        assert client.stats.other_messages == 1
        assert any("unit" in line for line in lines) and any("jaw angle" in line for line in lines)
    finally:
        client.stop()
        server.close()
