"""Review mode's Logic: a recorded log played as a device: play / pause, speed, step, seek, loop."""

from __future__ import annotations

from app.sources.log import ReplayControl
from app.window_logic import WindowLogic
from devices.errors import InvalidValueError
from sim.replay import MAX_SPEED, MIN_SPEED

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 10.0)  # the speed list's choices, within MIN_SPEED..MAX_SPEED
BIG_STEP_S = 1.0  # Shift+Left/Right


class ReviewLogic:
    def __init__(self, window: WindowLogic) -> None:
        self.window = window

    @property
    def replay(self) -> ReplayControl | None:
        return self.window.replay

    def need_replay(self) -> ReplayControl:
        if self.replay is None:
            raise InvalidValueError("no log open: open a recording in Review mode first")
        return self.replay

    def library_logs(self, text: str = "") -> list[dict]:
        """The library's logs, newest first, matching ``text`` (``app.library.store.describe_log``)."""
        return self.window.backend.library.logs(text)

    def open_library_log(self, entry: dict) -> None:
        """Open a log listed in the library; one that is gone is an error naming where it was."""
        if entry["status"] == "missing":
            raise InvalidValueError(f"{entry['path']}: the log is no longer there (moved or deleted); "
                                    "if it was moved, add it again with `palpate library add NEW_PATH`")
        self.open_log(entry["path"])

    def open_log(self, path: str) -> None:
        self.window.open(f"log:{path}")
        self.window.parameters.set("mode", "review")

    def play(self, on: bool) -> None:
        rp = self.need_replay()
        rp.play() if on else rp.pause()

    def set_speed(self, speed: float) -> None:
        if not (isinstance(speed, int | float) and MIN_SPEED <= speed <= MAX_SPEED):
            raise InvalidValueError(f"replay speed must be {MIN_SPEED:g}x to {MAX_SPEED:g}x, got {speed!r}")
        self.need_replay().set_speed(float(speed))

    def step(self, frames: int) -> None:
        rp = self.need_replay()
        if rp.playing:
            rp.pause()
        rp.step(frames)

    def seek(self, t_s: float) -> None:
        rp = self.need_replay()
        rp.seek(min(max(float(t_s), 0.0), rp.duration_s))
        if self.window.session is not None:
            self.window.session.history.clear()

    def jump(self, direction: int) -> None:
        """Seek ``BIG_STEP_S`` forward (1) or back (-1)."""
        self.seek(self.need_replay().position_s + direction * BIG_STEP_S)

    def set_loop(self, on: bool) -> None:
        self.need_replay().set_loop(on)
