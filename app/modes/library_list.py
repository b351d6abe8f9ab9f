"""The library's logs as a searchable list: Review mode opens a log from it (double-click or Open)."""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from app.modes.panel import button


def entry_text(e: dict) -> str:
    """Two lines per log: the file and whether it is still there; when (UTC), how long, trial / operator."""
    state = {"missing": "  [missing]", "changed": "  [changed]"}.get(e["status"], "")
    name = e["path"].rsplit("/", 1)[-1]
    facts = [e["started_utc"][:16].replace("T", " "), f"{e['duration_s']:.1f} s",
             *(x for x in (e["trial"], e["operator"]) if x)]
    return f"{name}{state}\n    " + " \u00b7 ".join(facts)


def entry_tip(e: dict) -> str:
    alerts = ", ".join(f"{k} {v}" for k, v in e["alerts"].items()) or "none"
    lines = [e["path"], f"source: {e['source']}", f"{e['frames']} frames, "
             f"{'intact' if e['intact'] else 'not intact'}, {e['lost_frames']} lost",
             f"markers: {len(e['markers'])}; alerts: {alerts}"]
    if e["note"]:
        lines.append(f"note: {e['note']}")
    if e["status"] == "missing":
        lines.append("the file is no longer at this path (moved or deleted)")
    return "\n".join(lines)


class LibraryList(QtWidgets.QGroupBox):
    """A search field over the library (path, trial, operator, note, source, markers) and its logs."""

    search_changed = QtCore.Signal(str)
    open_requested = QtCore.Signal(object)  # the entry (a dict of ``library list --json``)

    def __init__(self, parent=None) -> None:
        super().__init__("Library", parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.search = QtWidgets.QLineEdit()
        self.search.setPlaceholderText("search\u2026")
        self.search.setToolTip("search the file names, trials, operators, notes, sources and markers")
        self.search.setClearButtonEnabled(True)
        self.reload_button = button("\u21bb", "read the library again")
        self.reload_button.setMaximumWidth(32)
        self.open = button("Open", "open the selected log (or double-click it)")
        row.addWidget(self.search, 1)
        row.addWidget(self.reload_button)
        row.addWidget(self.open)
        lay.addLayout(row)
        self.logs = QtWidgets.QListWidget()
        self.logs.setMinimumHeight(90)
        self.logs.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.logs.setTextElideMode(QtCore.Qt.TextElideMode.ElideMiddle)
        self.logs.setAlternatingRowColors(True)
        lay.addWidget(self.logs)
        self.count = QtWidgets.QLabel("")
        lay.addWidget(self.count)
        self.search.textChanged.connect(self.search_changed.emit)
        self.reload_button.clicked.connect(lambda: self.search_changed.emit(self.search.text()))
        self.logs.itemActivated.connect(lambda it: self.open_requested.emit(it.data(QtCore.Qt.ItemDataRole.UserRole)))
        self.open.clicked.connect(self._open_selected)

    def show_logs(self, entries: list[dict]) -> None:
        self.logs.clear()
        grey = self.palette().color(QtGui.QPalette.ColorRole.PlaceholderText)
        for e in entries:
            it = QtWidgets.QListWidgetItem(entry_text(e))
            it.setData(QtCore.Qt.ItemDataRole.UserRole, e)
            it.setToolTip(entry_tip(e))
            if e["status"] == "missing":
                it.setForeground(grey)
            self.logs.addItem(it)
        missing = sum(e["status"] == "missing" for e in entries)
        self.count.setText(f"{len(entries)} log(s)" + (f", {missing} missing" if missing else "")
                           if entries else "no logs in the library match")

    def _open_selected(self) -> None:
        it = self.logs.currentItem()
        if it is not None:
            self.open_requested.emit(it.data(QtCore.Qt.ItemDataRole.UserRole))
