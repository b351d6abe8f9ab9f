"""Monitor mode's panel: a live source (port, emulator link, LSL stream) with its device file,
connect / disconnect, record with markers."""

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
        self._offers_shown = -1
        lay = QtWidgets.QVBoxLayout(self)
        lay.addWidget(QtWidgets.QLabel("Source (serial port, emulator link or LSL stream):"))
        row = QtWidgets.QHBoxLayout()
        self.port = QtWidgets.QComboBox()
        self.port.setEditable(True)
        self.port.setMinimumContentsLength(18)
        self.port.lineEdit().setPlaceholderText("/dev/ttyACM0, serial:PATH or lsl:NAME")
        self.refresh_ports_btn = button("\u21bb", "look again for serial ports and LSL streams")
        self.refresh_ports_btn.setMaximumWidth(32)
        row.addWidget(self.port, 1)
        row.addWidget(self.refresh_ports_btn)
        lay.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(QtWidgets.QLabel("Device file:"))
        self.device_file = QtWidgets.QLineEdit()
        self.device_file.setPlaceholderText("the window's (--device-file, or the shipped one)")
        self.device_file.setToolTip("how this source's board sends its frames ([wire]) and its array; "
                                    "remembered for each source")
        self.device_file_btn = button("\u2026", "choose a device file for this source")
        self.device_file_btn.setMaximumWidth(32)
        row.addWidget(self.device_file, 1)
        row.addWidget(self.device_file_btn)
        lay.addLayout(row)
        self.scan_label = QtWidgets.QLabel("")
        self.scan_label.setWordWrap(True)
        lay.addWidget(self.scan_label)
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
        self.device_file_btn.clicked.connect(lambda: act(self._choose_device_file))
        self.port.currentTextChanged.connect(self._source_changed)
        self.connect_btn.clicked.connect(lambda: act(lambda: logic.connect(self.source_text(),
                                                                           self.device_file.text())))
        self.disconnect_btn.clicked.connect(lambda: act(logic.disconnect))
        self.record.clicked.connect(lambda on: act(lambda: self.set_recording(on)))
        self.marker.clicked.connect(lambda: act(self._add_marker))
        self.marker_text.returnPressed.connect(lambda: act(self._add_marker))
        self.refresh_ports()
        last = logic.window.parameters["last_port"]
        if last:
            self.port.setEditText(last)

    def refresh_ports(self) -> None:
        """Look again for ports and LSL streams (in the background: the list fills when they answer)."""
        self.logic.scan()
        self.scan_label.setText("looking for serial ports and LSL streams\u2026")

    def _show_offers(self) -> None:
        text = self.port.currentText()
        self.port.blockSignals(True)
        self.port.clear()
        offers = self.logic.offers
        for offer in offers:
            self.port.addItem(offer.label, offer.spec)
            self.port.setItemData(self.port.count() - 1, offer.detail, QtCore.Qt.ItemDataRole.ToolTipRole)
        self.port.setEditText(text)
        self.port.blockSignals(False)
        ports = sum(o.spec.startswith("serial:") for o in offers)
        streams = sum(o.spec.startswith("lsl:") for o in offers)
        self.scan_label.setText(self.logic.scan_error or f"found {ports} serial port(s) and {streams} LSL "
                                "stream(s); an emulator's link: type its path")

    def _source_changed(self, text: str) -> None:
        index = self.port.findText(text)
        spec = self.port.itemData(index) if index >= 0 else text
        self.device_file.setText(self.logic.device_file_for(spec or ""))

    def _choose_device_file(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Device file for this source",
                                                        self.device_file.text(), "Device files (*.toml)")
        if path:
            self.device_file.setText(path)

    def source_text(self) -> str:
        """The spec of the offer picked, or what was typed."""
        index = self.port.findText(self.port.currentText())
        return (self.port.itemData(index) if index >= 0 else None) or self.port.currentText()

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
        elif opened.kind.mode == "monitor":
            self.info.setText(f"connected to {opened.label}" + (
                f" (read with {opened.files.device.name})" if opened.files is not None else ""))
        else:
            self.info.setText(f"no live source connected: {opened.label} is open")

    def refresh(self) -> None:
        if self._offers_shown != self.logic.offers_generation:
            self._offers_shown = self.logic.offers_generation
            self._show_offers()
        s = self.logic.window.session
        mismatch = s.pipeline.device_mismatch if s is not None and s.pipeline is not None else None
        if mismatch and self._mismatch_shown != mismatch:
            self._mismatch_shown = mismatch
            self.info.setText(f"warning: {mismatch}")
            self.window().statusBar().showMessage(f"warning: {mismatch}", 10000)
        if self.record.isChecked() != self.logic.recording:
            self._show_recording()
