"""Tool poses from an OpenIGTLink server (PLUS, a tracker): TRANSFORM messages, stamped on arrival.

``IgtlPoseClient`` connects to HOST:PORT on its own thread (a ``PoseThread``),
reads every message, keeps the TRANSFORMs (optionally only those of one device
name) as ``PoseSample``s stamped with ``time.monotonic()`` at arrival, the clock
frames carry, and a SENSOR named ``jaw_sensor`` (``JawAngle`` by default) as the
jaw's opening angle: its first value, in radians when its unit says radian, in
degrees when it has no unit. A server that goes away is reconnected to once a
second; bytes that are not OpenIGTLink cost one log line and the connection; a
TRANSFORM of the wrong size, a CRC that fails, an absurd pose are counted and
skipped. Blocking reads with a timeout: the thread sleeps while nothing arrives,
it never spins.
"""

from __future__ import annotations

import math
import socket
import struct
import time

from devices.igtl.framing import IgtlFormatError, MessageReader, read_transform, sensor_unit
from devices.poses.base import PoseThread
from devices.poses.sample import PoseSample

RECONNECT_S = 1.0
READ_TIMEOUT_S = 0.25
MAX_BODY_BYTES = 1 << 20
DEFAULT_JAW_SENSOR = "JawAngle"
UNIT_RADIAN = 0x08  # unit.md: radian, the SI derived unit after the seven base units
RADIAN = sensor_unit((UNIT_RADIAN, 1))


def read_jaw_angle_deg(body: bytes) -> float:
    """A SENSOR body's first value as a jaw angle in degrees (radian unit: converted; no unit: degrees)."""
    if len(body) < 10:
        raise IgtlFormatError(f"SENSOR body of {len(body)} bytes")
    count, _status, unit = struct.unpack_from(">BBQ", body)
    if count < 1 or len(body) != 10 + 8 * count:
        raise IgtlFormatError(f"SENSOR body of {len(body)} bytes for {count} values")
    (value,) = struct.unpack_from(">d", body, 10)
    if unit == RADIAN:
        return math.degrees(value)
    if unit == 0:
        return value
    raise IgtlFormatError(f"jaw angle SENSOR in unit {unit:#018x} (expected radian or none: degrees)")


class IgtlPoseClient(PoseThread):
    """Reads TRANSFORMs (and the jaw angle's SENSOR) from an OpenIGTLink server."""

    def __init__(self, host: str, port: int, *, name: str | None = None,
                 jaw_sensor: str = DEFAULT_JAW_SENSOR, log=None) -> None:
        self.host, self.port, self.name, self.jaw_sensor = host, int(port), name, jaw_sensor
        super().__init__(f"igtl:{host}:{port}" + (f"/{name}" if name else ""), log)

    def _run(self) -> None:
        first = True
        while not self._stop.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=2.0)
            except OSError as exc:
                if first:
                    self.log(f"OpenIGTLink pose server {self.host}:{self.port}: {exc.strerror or exc}; "
                             f"trying again every {RECONNECT_S:g} s")
                first = False
                self._stop.wait(RECONNECT_S)
                continue
            if not first:
                self.stats.reconnects += 1
            first = False
            self._connected = True
            self._last_line = ""
            try:
                self._read_from(sock)
            finally:
                self._connected = False
                sock.close()
            self._stop.wait(RECONNECT_S)

    def _read_from(self, sock: socket.socket) -> None:
        sock.settimeout(READ_TIMEOUT_S)
        reader = MessageReader(max_body_bytes=MAX_BODY_BYTES)
        while not self._stop.is_set():
            try:
                data = sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            now = time.monotonic()
            try:
                messages = reader.feed(data)
            except IgtlFormatError as exc:
                self.stats.bad += 1
                self.stats.last_bad = str(exc)
                self.log(f"OpenIGTLink pose server {self.host}:{self.port} sent something that is not "
                         f"OpenIGTLink ({exc}): reconnecting")
                return
            for _ in range(reader.crc_failures):
                self.bad("a message whose CRC does not match its body")
            reader.crc_failures = 0
            for header, body in messages:
                self._message(header, body, now)

    def _message(self, header, body: bytes, now: float) -> None:
        try:
            if header.type_name == "SENSOR" and header.device_name == self.jaw_sensor:
                self._put(PoseSample(now, header.device_name, None, header.timestamp_s,
                                     read_jaw_angle_deg(body)))
            elif header.type_name == "TRANSFORM" and (not self.name or header.device_name == self.name):
                self._put(PoseSample(now, header.device_name, read_transform(body), header.timestamp_s))
            else:
                self.stats.other_messages += 1
        except IgtlFormatError as exc:
            self.bad(f"a bad {header.type_name} {header.device_name!r} ({exc})")
