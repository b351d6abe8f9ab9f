"""Training mode's Logic: a scenario or a tissue to explore, the grasper's position, marks, reveal."""

from __future__ import annotations

from app.backend import Score, TissueContext, TrainingControl
from app.library.link import ProgressPoint
from app.window_logic import WindowLogic
from devices.errors import InvalidValueError, PalpateError

NUDGE_MM = (1.0, 5.0)  # an arrow key moves the grasper this far (with shift: the second)


class TrainingLogic:
    def __init__(self, window: WindowLogic) -> None:
        self.window = window
        self.trainee: str | None = None  # asked once; every scenario's score is stored under it
        self.store_error: str | None = None  # why the last score is not in the library
        self._stored_for: TrainingControl | None = None  # the attempt whose score is stored
        self._pending = None  # (attempt, score) revealed and not stored yet

    def scenarios(self) -> list[tuple[str, str]]:
        return self.window.backend.scenarios()

    def start(self, name: str | None) -> None:
        if not name:
            raise InvalidValueError("no training scenario chosen")
        self.window.attach(self.window.backend.open_scenario(name))
        self.window.parameters.set("mode", "training")

    @property
    def trainer(self) -> TrainingControl | None:
        return self.window.training

    def need_trainer(self) -> TrainingControl:
        if self.trainer is None:
            raise InvalidValueError("no training scenario running: pick one and press Start")
        return self.trainer

    def tissue(self) -> TissueContext | TrainingControl | None:
        """The tissue the open source grasps: the trainer's, a simulated log's, or None."""
        replay = self.window.replay
        return self.trainer or (replay.tissue if replay is not None else None)

    def move(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        tr = self.need_trainer()
        tr.set_position(x_mm, y_mm)
        return tr.position_mm

    def nudge(self, dx: int, dy: int, big: bool) -> tuple[float, float] | None:
        """Arrow keys: move by one step (``big``: the larger); nothing without a trainer."""
        if self.trainer is None:
            return None
        step = NUDGE_MM[1] if big else NUDGE_MM[0]
        x, y = self.trainer.position_mm
        return self.move(x + dx * step, y + dy * step)

    def mark(self, x_mm: float, y_mm: float) -> list[tuple[float, float]]:
        tr = self.need_trainer()
        tr.mark(x_mm, y_mm)
        return list(tr.marks)

    def clear_marks(self) -> None:
        self.need_trainer().clear_marks()

    def set_trainee(self, name: str) -> str:
        """Who is training; a score revealed before the name was given is stored now."""
        self.trainee = self.window.backend.library.trainee_name(name)
        self._store_pending()
        return self.trainee

    def history(self) -> list[ProgressPoint]:
        """The trainee's scored sessions, oldest first (none without a trainee or a readable library)."""
        if not self.trainee:
            return []
        try:
            return self.window.backend.library.progress(self.trainee)
        except PalpateError as exc:
            self.store_error = " ".join(str(exc).split())
            return []

    def reveal(self) -> Score:
        """Score the marks; a scenario's score is stored under the trainee (once per attempt)."""
        tr = self.need_trainer()
        score = tr.reveal()
        if score.raw is not None and self._stored_for is not tr:
            self._pending = (tr, score.raw)
            self._store_pending()
        return score

    def _store_pending(self) -> None:
        if self._pending is None:
            return
        if not self.trainee:
            self.store_error = "no trainee name yet: give it above and this score is saved"
            return
        tr, raw = self._pending
        self._pending = None
        try:
            self.window.backend.library.add_score(self.trainee, raw.as_dict())
            self._stored_for = tr
            self.store_error = None
        except PalpateError as exc:  # the score is shown all the same
            self.store_error = " ".join(str(exc).split())
