"""Training mode's panel: scenario picker, the tissue drawing, mark / reveal, the score."""

from __future__ import annotations

import html

from PySide6 import QtCore, QtWidgets

from app.backend import Opened
from app.modes.panel import ModePanel, button
from app.modes.tissue_map import TissueMap
from app.modes.trainee_box import TraineeBox
from app.modes.training import TrainingLogic


class TrainingPanel(ModePanel):
    mode = "training"

    def __init__(self, logic: TrainingLogic, act, parent=None) -> None:
        super().__init__(logic, act, parent)
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.scenario = QtWidgets.QComboBox()
        self.start = button("Start", "start the chosen scenario (new hidden inclusions)")
        row.addWidget(QtWidgets.QLabel("Scenario:"))
        row.addWidget(self.scenario, 1)
        row.addWidget(self.start)
        lay.addLayout(row)
        lay.addWidget(self.form)
        self.description = QtWidgets.QLabel("")
        self.description.setWordWrap(True)
        lay.addWidget(self.description)
        self.tissue = TissueMap()
        lay.addWidget(self.tissue, 1)
        hint = QtWidgets.QLabel("Arrows move the grasper (shift: 5 mm), click or drag to move; "
                                "right-click or M marks a suspected inclusion.")
        hint.setWordWrap(True)
        lay.addWidget(hint)
        row = QtWidgets.QHBoxLayout()
        self.mark = button("Mark here", "mark a suspected inclusion at the grasp centre")
        self.clear = button("Clear marks")
        self.reveal = button("Reveal && score")
        for b in (self.mark, self.clear, self.reveal):
            row.addWidget(b)
        lay.addLayout(row)
        self.score = QtWidgets.QLabel("Find the hidden inclusions, mark them, then reveal.")
        self.score.setWordWrap(True)
        self.score.setTextFormat(QtCore.Qt.TextFormat.RichText)
        lay.addWidget(self.score)
        self.score.setSizePolicy(QtWidgets.QSizePolicy.Policy.Preferred,
                                 QtWidgets.QSizePolicy.Policy.Minimum)  # never squeezed below its text
        self.trainee = TraineeBox()
        lay.addWidget(self.trainee)
        self._asked = False  # the name is asked once, at the first Start or Reveal
        self._last_score = None
        for name, _desc in logic.scenarios():
            self.scenario.addItem(name, name)
        self.start.clicked.connect(lambda: act(self._start))
        self.trainee.name_entered.connect(lambda text: act(lambda: self._set_trainee(text)))
        self.tissue.moved.connect(lambda x, y: act(lambda: self._moved(logic.move(x, y))))
        self.tissue.marked.connect(lambda x, y: act(lambda: self._marked(x, y)))
        self.mark.clicked.connect(lambda: act(lambda: self._marked(*self.tissue.position_mm)))
        self.clear.clicked.connect(lambda: act(self._clear))
        self.reveal.clicked.connect(lambda: act(self._reveal))
        self._show_trainee()

    def _moved(self, position_mm) -> None:
        if position_mm is not None:
            self.tissue.set_position(*position_mm)

    def _marked(self, x_mm: float, y_mm: float) -> None:
        self.tissue.marks = self.logic.mark(x_mm, y_mm)
        self.tissue.update()

    def _clear(self) -> None:
        self.logic.clear_marks()
        self.tissue.marks = []
        self.tissue.update()

    def ask_trainee(self) -> None:
        """Ask who is training, once (inline: the session goes on while they answer)."""
        if not self._asked and not self.logic.trainee:
            self._asked = True
            self.trainee.ask()

    def _set_trainee(self, text: str) -> None:
        self.logic.set_trainee(text)  # also stores a score revealed before the name was given
        self._show_trainee()
        if self._last_score is not None:
            self._show_score(self._last_score)

    def _show_trainee(self) -> None:
        self.trainee.show_trainee(self.logic.trainee, self.logic.history())

    def _start(self) -> None:
        self.ask_trainee()
        self.logic.start(self.scenario.currentData())

    def _reveal(self) -> None:
        self.ask_trainee()
        result = self.logic.reveal()
        self.tissue.truth = list(result.truth)
        self.tissue.update()
        self._last_score = result
        self._show_score(result)
        self._show_trainee()

    def _show_score(self, result) -> None:
        note = ""
        if result.raw is not None:
            note = (f"<br><i>not saved: {html.escape(self.logic.store_error)}</i>" if self.logic.store_error
                    else f"<br>saved for {html.escape(self.logic.trainee or '')}")
        self.score.setText(result.html + note)

    def show_context(self, opened: Opened | None) -> None:
        """The tissue of the open source: a scenario, a freely explored tissue, a simulated log, or none."""
        tissue = self.logic.tissue()
        tr = self.logic.trainer
        if tissue is not None:
            self.tissue.set_patch(tissue.size_mm, tissue.footprint_mm, tissue.position_mm)
            self.description.setText(tissue.description)
        elif opened is not None:
            self.description.setText(f"{opened.label} is no simulation: there is no tissue to show.")
        i = self.scenario.findData(tr.scenario) if tr is not None and tr.scenario else -1
        self.scenario.setCurrentIndex(i)
        self.scenario.setPlaceholderText(f"tissue: {tissue.name}" if tissue is not None and i < 0 else "(none)")
        if tr is None:
            self.score.setText("")
        else:
            self.score.setText("Find the hidden inclusions, mark them, then reveal." if tr.scenario
                               else "Explore; reveal shows the inclusions.")

    def shown(self) -> None:
        self.tissue.setFocus()

    def key_space(self) -> None:
        if self.logic.trainer is not None:
            self._marked(*self.logic.trainer.position_mm)

    def key_step(self, direction: int, big: bool) -> None:
        self._moved(self.logic.nudge(direction, 0, big))

    def key_move_y(self, direction: int, big: bool) -> None:
        self._moved(self.logic.nudge(0, direction, big))
