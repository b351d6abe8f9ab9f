"""Monitor mode's panel: serial port or emulator path, connect / disconnect, record with markers."""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from app.backend import Opened
from app.modes.monitor import MonitorLogic
from app.modes.panel import ModePanel, button


class MonitorPanel(ModePanel):
    mode = "monitor"

    def __init__(self, logic: MonitorLogic, act, parent=None) -> None:
        super().__init__(logic, act, parent)
        self._mismatch_shown: str | None = None
        lay = QtWidgets.QVBoxLayout(self)
        lay.addWidget(QtWidgets.QLabel("Serial port or emulator path:"))
        row = QtWidgets.QHBoxLayout()
        self.port = QtWidgets.QComboBox()
        self.port.setEditable(True)
        self.port.setMinimumContentsLength(18)
        self.refresh_ports_btn = button("\u21bb", "rescan serial ports")
        self.refresh_ports_btn.setMaximumWidth(32)
        row.addWidget(self.port, 1)
        row.addWidget(self.refresh_ports_btn)
        lay.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        self.connect_btn = button("Connect")
        self.disconnect_btn = button("Disconnect")
        row.addWidget(self.connect_btn)
        row.addWidget(self.disconnect_btn)
        lay.addLayout(row)
        lay.addWidget(self.form)
        box = QtWidgets.QGroupBox("Recording")
        bl = QtWidgets.QVBoxLayout(box)
        row = QtWidgets.QHBoxLayout()
        self.record = button("\u25cf Record")
        self.record.setCheckable(True)
        row.addWidget(self.record)
        self.rec_label = QtWidgets.QLabel("not recording")
        self.rec_label.setWordWrap(True)
        row.addWidget(self.rec_label, 1)
        bl.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        self.marker_text = QtWidgets.QLineEdit()
        self.marker_text.setPlaceholderText("marker text")
        self.marker = button("Add marker")
        row.addWidget(self.marker_text, 1)
        row.addWidget(self.marker)
        bl.addLayout(row)
        lay.addWidget(box)
        self.info = QtWidgets.QLabel("")
        self.info.setWordWrap(True)
        lay.addWidget(self.info)
        lay.addStretch(1)
        self.refresh_ports_btn.clicked.connect(lambda: act(self.refresh_ports))
        self.connect_btn.clicked.connect(lambda: act(lambda: logic.connect(self.port.currentText())))
        self.disconnect_btn.clicked.connect(lambda: act(logic.disconnect))
        self.record.clicked.connect(lambda on: act(lambda: self.set_recording(on)))
        self.marker.clicked.connect(lambda: act(self._add_marker))
        self.marker_text.returnPressed.connect(lambda: act(self._add_marker))
        self.refresh_ports()
        last = logic.window.parameters["last_port"]
        if last:
            self.port.setEditText(last)

    def refresh_ports(self) -> None:
        text = self.port.currentText()
        self.port.clear()
        for path, desc in self.logic.ports():
            self.port.addItem(path, path)
            self.port.setItemData(self.port.count() - 1, desc, QtCore.Qt.ItemDataRole.ToolTipRole)
        self.port.setEditText(text)

    def set_recording(self, on: bool) -> None:
        try:
            path = self.logic.set_recording(on)
            if path is not None:
                self.rec_label.setText(f"recording to {path}" if on else f"saved {path}")
            if not on and self.logic.library_warning:
                self.rec_label.setText(f"saved {path} (not added to the library)")
                self.window().statusBar().showMessage(self.logic.library_warning, 15000)
        finally:
            self._show_recording()

    def _show_recording(self) -> None:
        recording = self.logic.recording
        self.record.setChecked(recording)
        self.record.setText("\u25a0 Stop" if recording else "\u25cf Record")

    def _add_marker(self) -> None:
        text = self.logic.add_marker(self.marker_text.text())
        self.marker_text.clear()
        self.window().statusBar().showMessage(f"marker added: {text}", 3000)

    def show_context(self, opened: Opened | None) -> None:
        self._show_recording()
        if opened is None:
            self.info.setText("disconnected")
        elif opened.port is not None:
            self.port.setEditText(opened.port)
            self.info.setText(f"connected to {opened.port}")
        else:
            self.info.setText(f"no port connected: {opened.label} is open")

    def refresh(self) -> None:
        s = self.logic.window.session
        mismatch = s.pipeline.device_mismatch if s is not None and s.pipeline is not None else None
        if mismatch and self._mismatch_shown != mismatch:
            self._mismatch_shown = mismatch
            self.info.setText(f"warning: {mismatch}")
            self.window().statusBar().showMessage(f"warning: {mismatch}", 10000)
        if self.record.isChecked() != self.logic.recording:
            self._show_recording()
