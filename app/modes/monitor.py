"""Monitor mode's Logic: a serial port (or an emulator's link), recording with markers."""

from __future__ import annotations

from pathlib import Path

from app.window_logic import WindowLogic
from devices.errors import InvalidValueError


class MonitorLogic:
    def __init__(self, window: WindowLogic) -> None:
        self.window = window
        self.library_warning: str | None = None  # why the last saved log is not in the library

    def ports(self) -> list[tuple[str, str]]:
        return self.window.backend.list_ports()

    def connect(self, path: str) -> None:
        path = path.strip()
        if not path:
            raise InvalidValueError("no serial port: pick one from the list or type a path (an emulator's --link)")
        self.window.attach(self.window.backend.open(f"serial:{path}"))
        self.window.parameters.set("last_port", path)

    def disconnect(self) -> None:
        if self.recording:
            self.set_recording(False)
        self.window.detach()

    @property
    def recording(self) -> bool:
        s = self.window.session
        return s is not None and s.recorder is not None

    def set_recording(self, on: bool) -> Path | None:
        """Start (the new log's path) or stop (the saved log's path) recording the open source."""
        s = self.window.session
        if on:
            if s is None:
                raise InvalidValueError("nothing to record: connect to a port first")
            if s.info is None:
                raise InvalidValueError("nothing to record yet: the device has not described itself (no HELLO)")
            rec = self.window.backend.make_recorder(s)
            s.start_recording(rec)
            return rec.path
        if s is not None and s.recorder is not None:
            link = s.stop_recording()
            self.library_warning = link.library_warning  # the log is saved; its index may not be
            return link.path
        return None

    def add_marker(self, text: str) -> str:
        s = self.window.session
        if s is None:
            raise InvalidValueError("not recording: connect and start a recording before adding a marker")
        text = text.strip() or "marker"
        s.add_marker(text)
        return text
