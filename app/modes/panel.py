"""What every mode's panel is: built on its Logic, it binds controls and redraws what the Logic holds."""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtWidgets

from app.backend import Opened
from app.parameter_form import ParameterForm


def button(text: str, tip: str = "") -> QtWidgets.QPushButton:
    b = QtWidgets.QPushButton(text)
    if tip:
        b.setToolTip(tip)
    return b


class ModePanel(QtWidgets.QWidget):
    """Base of the mode panels. ``act`` runs a user action and shows its error (the window's).

    ``form`` shows the parameters of this mode's group (``app.parameters``).
    """

    mode = ""

    def __init__(self, logic, act: Callable, parent=None) -> None:
        super().__init__(parent)
        self.logic = logic
        self.act = act
        self.form = ParameterForm(logic.window.parameters, self.mode, act)

    def show_context(self, opened: Opened | None) -> None:
        """A source was attached (or, with None, detached): show what it is."""

    def refresh(self) -> None:
        """Once per tick: follow what changes without a user action (a replay's position)."""

    def shown(self) -> None:
        """The window switched to this mode."""

    def key_space(self) -> None:
        pass

    def key_step(self, direction: int, big: bool) -> None:
        pass

    def key_move_y(self, direction: int, big: bool) -> None:
        pass
