"""Pose senders written apart from Palpate: an OpenIGTLink TRANSFORM server and a JSON-lines writer.

Each sends a schedule of poses at a set rate and keeps what it sent and when
(``time.monotonic()``, one clock for every process of this machine), so a test
compares what Palpate recorded with what was sent. The TRANSFORM encoder and CRC
are the test's own (tests/igtl/test_pose_client.py, tests/igtl/igtl_client.py).
"""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import threading
import time

import numpy as np

from tests.igtl.igtl_client import crc64_bitwise


def igtl_message(type_name: str, name: str, body: bytes, unix_s: float = 0.0) -> bytes:
    stamp = (int(unix_s) << 32) | int((unix_s % 1) * 2**32) if unix_s else 0
    return struct.pack(">H12s20sQQQ", 1, type_name.encode(), name.encode(), stamp, len(body),
                       crc64_bitwise(body)) + body


def transform(name: str, matrix: np.ndarray, unix_s: float = 0.0) -> bytes:
    """A TRANSFORM (transform.md): the upper 3x4, column by column, float32 big-endian."""
    body = struct.pack(">12f", *np.asarray(matrix)[:3, :3].T.reshape(-1), *np.asarray(matrix)[:3, 3])
    return igtl_message("TRANSFORM", name, body, unix_s)


def sensor_radians(name: str, value_rad: float) -> bytes:
    """A SENSOR of one value in radians (sensordata.md, unit.md: radian 0x08 ^ 1 in the first slot)."""
    unit = ((0x08 << 4) | 1) << 50
    return igtl_message("SENSOR", name, struct.pack(">BBQd", 1, 0, unit, value_rad))


def pose(k: int) -> np.ndarray:
    """The k-th pose of a schedule: a turning, moving tool, exact in float32."""
    a = 0.05 * k
    m = np.eye(4)
    m[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    m[:3, 3] = (10.0 + 0.5 * k, -20.25, 35.5)
    return m.astype(np.float32).astype(np.float64)


class Sent:
    """What a sender sent: (monotonic time sent, index k, matrix or None, jaw angle deg or NaN)."""

    def __init__(self) -> None:
        self.items: list[tuple[float, int, np.ndarray | None, float]] = []
        self.lock = threading.Lock()

    def add(self, at: float, k: int, matrix, jaw_deg: float = math.nan) -> None:
        with self.lock:
            self.items.append((at, k, matrix, jaw_deg))


class TransformServer:
    """Accepts one client and sends ``pose(k)`` as ToolToReference every ``period_s``, for ``count``
    poses, pausing ``pause_s`` after pose ``pause_after``; ``extra`` bad messages are sent at k = 5."""

    def __init__(self, count: int, period_s: float = 0.05, pause_after: int | None = None,
                 pause_s: float = 0.0, name: str = "ToolToReference") -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.sent = Sent()
        self.count, self.period_s, self.name = count, period_s, name
        self.pause_after, self.pause_s = pause_after, pause_s
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.listener.settimeout(60)
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        with conn:
            try:
                self._send_all(conn)
            except OSError:  # the client went away (the recording ended first)
                return
            self.done.set()
            time.sleep(30)  # hold the connection: the client, not the server, ends it

    def _send_all(self, conn) -> None:
        for k in range(self.count):
            if k == 5:  # absurd and broken ones, counted and skipped by the client
                skew = pose(k).copy()
                skew[0, 1] += 0.5  # not a rotation
                nan = pose(k).copy()
                nan[1, 3] = math.nan
                bad_crc = bytearray(transform(self.name, pose(k)))
                bad_crc[-1] ^= 0xFF
                conn.sendall(transform(self.name, skew) + transform(self.name, nan) + bytes(bad_crc))
            at = time.monotonic()  # before it leaves: it cannot arrive before this
            conn.sendall(transform(self.name, pose(k), 1.0e9 + k))
            self.sent.add(at, k, pose(k))
            if self.pause_after is not None and k == self.pause_after:
                time.sleep(self.pause_s)
            time.sleep(self.period_s)

    def close(self) -> None:
        self.listener.close()


class JsonLinesWriter:
    """Writes JSON pose lines into a named pipe it makes: position + quaternion every ``period_s``,
    a jaw angle from ``jaw_deg(k)`` (None: none), and a few malformed and absurd lines at k = 5."""

    def __init__(self, path, count: int, period_s: float = 0.05, jaw_deg=None, start_after_s: float = 0.0) -> None:
        self.path = str(path)
        os.mkfifo(self.path)
        self.sent = Sent()
        self.count, self.period_s, self.jaw_deg, self.start_after_s = count, period_s, jaw_deg, start_after_s
        self.thread = threading.Thread(target=self._write, daemon=True)
        self.thread.start()

    def _write(self) -> None:
        with open(self.path, "w") as f:  # blocks until the reader opens it
            time.sleep(self.start_after_s)
            for k in range(self.count):
                m = pose(k)
                a = 0.05 * k  # a turn about z: quaternion (0, 0, sin a/2, cos a/2)
                obj = {"name": "ToolToReference", "t": 1000.0 + k, "position_mm": m[:3, 3].tolist(),
                       "quaternion_xyzw": [0.0, 0.0, math.sin(a / 2), math.cos(a / 2)]}
                jaw = None if self.jaw_deg is None else self.jaw_deg(k)
                if jaw is not None:
                    obj["jaw_angle_deg"] = jaw
                if k == 5:
                    f.write("not json\n")
                    f.write('{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}\n')
                    f.write('{"position_mm": [NaN, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}\n')
                    f.write('{"name": "no pose here"}\n')
                at = time.monotonic()
                f.write(json.dumps(obj) + "\n")
                f.flush()
                self.sent.add(at, k, self.expected(k), math.nan if jaw is None else float(jaw))
                time.sleep(self.period_s)

    @staticmethod
    def expected(k: int) -> np.ndarray:
        """The matrix the k-th line describes, computed here from its angle (not from the quaternion)."""
        a = 0.05 * k
        m = np.eye(4)
        m[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
        m[:3, 3] = pose(k)[:3, 3]
        return m
