"""Training mode's Logic: a scenario or a tissue to explore, the grasper's position, marks, reveal."""

from __future__ import annotations

from app.backend import Score, TissueContext, TrainingControl
from app.window_logic import WindowLogic
from devices.errors import InvalidValueError

NUDGE_MM = (1.0, 5.0)  # an arrow key moves the grasper this far (with shift: the second)


class TrainingLogic:
    def __init__(self, window: WindowLogic) -> None:
        self.window = window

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

    def reveal(self) -> Score:
        return self.need_trainer().reveal()
