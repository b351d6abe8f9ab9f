"""Monitor mode's Logic: a live source of any kind the registry offers (a serial board, an emulator's
link, an LSL stream), each with the device file it is read with, and recording with markers."""

from __future__ import annotations

import json
import threading
from pathlib import Path

from app.sources import KINDS, Offer, parse_source_spec
from app.window_logic import WindowLogic
from devices.errors import InvalidValueError

LIVE_KINDS = tuple(name for name, kind in KINDS.items() if kind.mode == "monitor")


def monitor_spec(text: str) -> str:
    """What the Monitor's source box holds as a spec: ``serial:PATH``, ``lsl:NAME``, or a bare
    path (a port or an emulator's link) as ``serial:PATH``."""
    text = text.strip()
    if not text:
        raise InvalidValueError("no source: pick a port or an LSL stream from the list, or type a path "
                                "(an emulator's --link)")
    name, sep, _ = text.partition(":")
    if sep and name in KINDS:
        kind, _target = parse_source_spec(text)
        if kind.mode != "monitor":
            raise InvalidValueError(f"{text}: the Monitor opens {', '.join(k + ':' for k in LIVE_KINDS)} "
                                    f"sources ({kind.name}: opens in {kind.mode} mode)")
        return text
    return f"serial:{text}"


class MonitorLogic:
    def __init__(self, window: WindowLogic) -> None:
        self.window = window
        self.library_warning: str | None = None  # why the last saved log is not in the library
        self._offers: list[Offer] = []
        self.offers_generation = 0  # bumped when a scan has found what there is
        self.scan_error: str | None = None
        self._scan: threading.Thread | None = None

    # what there is to open
    def scan(self) -> None:
        """Look for live sources (ports, LSL streams) in the background: LSL takes a second to answer."""
        if self._scan is not None and self._scan.is_alive():
            return
        self._scan = threading.Thread(target=self._run_scan, name="monitor-scan", daemon=True)
        self._scan.start()

    def _run_scan(self) -> None:
        try:
            offers, error = self.window.backend.offers(), None
        except Exception as exc:  # noqa: BLE001 - a scan that fails is a line in the panel, not a crash
            offers, error = [], f"could not list sources: {exc}"
        self._offers, self.scan_error = offers, error
        self.offers_generation += 1

    @property
    def offers(self) -> list[Offer]:
        return list(self._offers)

    def scanning(self) -> bool:
        return self._scan is not None and self._scan.is_alive()

    # device files, one per source
    def device_files(self) -> dict[str, str]:
        try:
            known = json.loads(self.window.parameters["source_device_files"] or "{}")
        except ValueError:
            return {}
        return {str(k): str(v) for k, v in known.items()} if isinstance(known, dict) else {}

    def device_file_for(self, text: str) -> str:
        """The device file last used with this source ("" for the window's own)."""
        try:
            return self.device_files().get(monitor_spec(text), "")
        except InvalidValueError:
            return ""

    def connect(self, text: str, device_file: str = "") -> None:
        """Open the source in the box, read with ``device_file`` ("" for the window's own)."""
        spec = monitor_spec(text)
        device = device_file.strip()
        if device and not Path(device).is_file():
            raise InvalidValueError(f"device file {device}: no such file")
        self.window.attach(self.window.backend.open(spec, device_file=Path(device) if device else None))
        self.window.parameters.set("last_port", text.strip())
        known = self.device_files()
        if device:
            known[spec] = device
        else:
            known.pop(spec, None)
        self.window.parameters.set("source_device_files", json.dumps(known, sort_keys=True))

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
                raise InvalidValueError("nothing to record: connect to a source first")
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
