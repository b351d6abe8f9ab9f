"""Helpers shared by the subcommands: checked number arguments and SIGTERM handling.

argparse calls the ``*_arg`` factories' functions with the flag's text; a bad
value raises ``argparse.ArgumentTypeError``, which the parser prints on one line
naming the flag, exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def finite_arg(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
               what: str = "") -> Callable[[str], float]:
    """An argparse type: a finite float in [lo, hi] (``lo_open``: lo excluded); ``what`` names the unit."""
    unit = f" {what}" if what else ""

    def parse(text: str) -> float:
        value = _number(text)
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        too_low = lo is not None and (value < lo or (lo_open and value == lo))
        too_high = hi is not None and value > hi
        if too_low or too_high:
            left = "(" if lo_open else "["
            if lo is None:
                rng = f"at most {hi:g}{unit}"
            elif hi is None:
                rng = f"{'>' if lo_open else '>='} {lo:g}{unit}"
            else:
                rng = f"in {left}{lo:g}, {hi:g}]{unit}"
            raise argparse.ArgumentTypeError(f"must be {rng}: {text!r}")
        return value

    return parse


def int_arg(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be a whole number {rng}: {text!r}")
        return value

    return parse


def taxel_arg(text: str) -> tuple[int, int]:
    """An argparse type: ``ROW,COL`` of a taxel (whole numbers >= 0)."""
    try:
        r, c = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants ROW,COL, got {text!r}") from None
    if r < 0 or c < 0:
        raise argparse.ArgumentTypeError(f"ROW,COL must be >= 0, got {text!r}")
    return r, c


SEED_MAX = 2**63 - 1
seed_arg = int_arg(0, SEED_MAX)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt, so ``finally`` clean-up runs."""

    def on_term(signum, frame):  # noqa: ARG001 - signal API
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def stop_on_signal(*, second_raises: bool = True,
                   signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[threading.Event]:
    """Within the block, Ctrl-C or SIGTERM sets the yielded event instead of raising.

    For loops that write a file: they stop between two writes, never inside one
    (a KeyboardInterrupt raised mid-write can leave a half record before the
    footer). With ``second_raises`` a second signal raises KeyboardInterrupt, so
    a stuck loop can still be broken; without it every signal only sets the event,
    so the clean-up inside the block (closing a log) cannot be cut short by a
    second SIGTERM; and after the block a signal whose default would kill the
    process is ignored (the command is done and only exiting: a second SIGTERM
    50 ms after the first must not turn a clean close into a kill's exit status).
    Off the main thread (no signal handlers there) the event is only set by the caller.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def on_signal(signum, frame):  # noqa: ARG001 - signal API
        if stop.is_set() and second_raises:
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            # a command that wrote a log has finished when its block ends: a signal whose default action
            # would kill the process now only cuts its exit short (a kill's status after a clean close),
            # so it is ignored from here on (SIG_IGN: Python's own handlers are gone during finalisation)
            signal.signal(sig, signal.SIG_IGN if not second_raises and handler is signal.SIG_DFL else handler)


# what ends a command that writes a log: Ctrl-C, a kill, and the terminal closing
LOG_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def stop_writing_on_signal() -> contextlib.AbstractContextManager[threading.Event]:
    """``stop_on_signal`` for a command that writes a log: every signal only asks it to stop, so a
    second SIGTERM 50 ms after the first, or the terminal closing, still leaves the log closed."""
    return stop_on_signal(second_raises=False, signals=LOG_SIGNALS)


def pose_args(p) -> None:
    """``--pose SPEC`` and ``--jaw-from-pose``: the tool's pose source of a headless session (docs/igtl.md)."""
    p.add_argument("--pose", default=None, metavar="SPEC",
                   help="the tool's pose source, recorded beside the frames on their clock: "
                        "igtl:HOST:PORT[/TRANSFORM][;jaw=SENSOR] (TRANSFORMs from an OpenIGTLink server: "
                        "PLUS, a tracker), jsonl:PATH (JSON lines from a named pipe or a growing file) "
                        "or lsl:NAME (an LSL stream of poses); docs/igtl.md, 'Tool pose in'")
    p.add_argument("--jaw-from-pose", action="store_true",
                   help="take the jaw gap from the pose source's jaw angle (gap = hinge_mm x tan(angle), "
                        "the device file's [jaw] hinge_mm) in place of the encoder's")
