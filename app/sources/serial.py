"""``serial:PATH``: a board on a serial port (or an emulator's pty), read as its device file's [wire] says."""

from __future__ import annotations

from app.backend import Opened
from app.sources import Offer
from devices.serial_source import SerialSource


def open(backend, target: str, *, device_file=None, baudrate=None) -> Opened:  # noqa: A001
    """Protocol v1 (HELLO describes the board) unless a device file says how the board sends."""
    from app.sources import KINDS
    path = backend.device_file_for(device_file)
    files = backend.files_for(device_file)
    if path is None:
        source = SerialSource(target) if baudrate is None else SerialSource(target, baudrate=baudrate)
    else:
        device = files.device_config
        source = SerialSource.for_wire(target, device.wire, device.info, baudrate=baudrate)
    return Opened(KINDS["serial"], source, f"serial {target}", port=target, files=files)


def offers(backend) -> list[Offer]:
    """The serial ports pyserial finds (emulator ptys are not listed: type their path)."""
    return [Offer(f"serial:{path}", path, description) for path, description in backend.list_ports()]
