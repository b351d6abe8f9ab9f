"""Widgets bound to ``app.parameters``: one row per parameter of a group, two-way, without loops.

A widget's change goes to ``Parameters.set`` (through the window's ``act``, so a
refused value is shown, not raised); a change made elsewhere (a command, a test,
the screenshot command) moves the widget, with its signals blocked (napari's
blocker), so the two never feed each other.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtCore, QtWidgets

from app.parameters import Choice, Fraction, Number, Parameter, Parameters, Text, Toggle


class ParameterForm(QtWidgets.QWidget):
    """A form of the parameters of ``group``; ``widgets[key]`` is each one's editor."""

    def __init__(self, parameters: Parameters, group: str, act: Callable, parent=None) -> None:
        super().__init__(parent)
        self.parameters = parameters
        self.widgets: dict[str, QtWidgets.QWidget] = {}
        form = QtWidgets.QFormLayout(self)
        form.setContentsMargins(0, 0, 0, 0)
        for p in parameters.in_group(group):
            editor = self._editor(p, act)
            self.widgets[p.key] = editor
            form.addRow(p.label, editor)
            parameters.observe(p.key, lambda value, e=editor, k=p.kind: _show(e, k, value))

    def set_value(self, key: str, value) -> None:
        """What a person does with the widget of ``key`` (tests and scripts use it)."""
        self.parameters.set(key, value)

    def _editor(self, p: Parameter, act: Callable) -> QtWidgets.QWidget:
        kind = p.kind

        def apply(value):
            act(lambda: self.parameters.set(p.key, value))

        if isinstance(kind, Choice):
            editor = QtWidgets.QComboBox()
            for value, label in kind.options:
                editor.addItem(label, value)
            editor.currentIndexChanged.connect(lambda _i: apply(editor.currentData()))
        elif isinstance(kind, Fraction):
            editor = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
            editor.setRange(0, 100)
            editor.valueChanged.connect(lambda v: apply(v / 100.0))
        elif isinstance(kind, Number):
            editor = QtWidgets.QDoubleSpinBox()
            editor.setRange(kind.lo, kind.hi)
            editor.setDecimals(kind.decimals)
            if kind.unit:
                editor.setSuffix(f" {kind.unit}")
            editor.valueChanged.connect(apply)
        elif isinstance(kind, Toggle):
            editor = QtWidgets.QCheckBox(kind.text)
            editor.toggled.connect(apply)
        elif isinstance(kind, Text):
            editor = QtWidgets.QLineEdit()
            editor.editingFinished.connect(lambda: apply(editor.text()))
        else:
            raise TypeError(f"no widget for a {type(kind).__name__} parameter ({p.key})")
        return editor


def _show(editor: QtWidgets.QWidget, kind, value) -> None:
    """Move ``editor`` to ``value`` without it reporting the move back."""
    blocker = QtCore.QSignalBlocker(editor)
    if isinstance(kind, Choice):
        editor.setCurrentIndex(editor.findData(value))
    elif isinstance(kind, Fraction):
        editor.setValue(int(round(value * 100)))
    elif isinstance(kind, Number):
        editor.setValue(value)
    elif isinstance(kind, Toggle):
        editor.setChecked(value)
    else:
        editor.setText(value)
    del blocker
