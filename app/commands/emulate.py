"""``palpate emulate``: a protocol-v1 sensor on a pty, for running Palpate without hardware."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator

from app.cli import EXIT_INTERRUPTED
from app.commands._common import finite_arg, int_arg, seed_arg

_positive = finite_arg(0.0, lo_open=True)
_taxels = int_arg(1, 64)  # the protocol's range (docs/protocol.md)
_rate = finite_arg(1.0, 10000.0, what="Hz")
MAX_FORCE_N = 1000.0  # as simulate's: far above any grasp, keeps counts finite
_force = finite_arg(0.0, MAX_FORCE_N, what="N")
_position = finite_arg(-1e6, 1e6, what="mm")
DEFAULT_FORCE_N = 6.0  # the simulator's grasp: a few newtons, half the 12 N overforce limit
DEFAULT_VIBRATION_N = 1.5


def _fault(text: str):
    from devices.faults import Fault

    try:
        return Fault.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub) -> None:
    p = sub.add_parser(
        "emulate",
        help="stream a simulated sensor over a pty linked at --link",
        description=(
            "Create a pseudo-terminal, link its device path at --link and stream wire protocol v1 "
            "in real time (HELLO first and twice a second, then FRAMEs, and with the simulator JAW "
            "packets of the simulated jaw gap) of a calm, plausible sensor: "
            "the tissue simulator grasping a tissue (default: healthy liver, liver-with-tumour "
            "at (45, 15) mm, clear of its tumour) in repeating grasps of --force-n newtons (a few newtons: no overforce unless "
            "asked for), or with --synthetic the protocol's test pattern. Runs until Ctrl-C or "
            "--duration. Faults can be injected for tests and demos."
        ),
        epilog=(
            "fault syntax KIND[=VALUE][@EVERY_S][+AT_S]: bitflip=N, drop=N (bytes), garbage=N (bytes), "
            "stall=S, disconnect=S (down for S seconds, then a new pty at the same link), status=CODE; "
            "e.g. --fault bitflip=2@0.5 --fault disconnect=1@10+5"
        ),
    )
    p.add_argument("--link", required=True, metavar="PATH", help="where to link the pty (e.g. /tmp/palpate-sensor)")
    p.add_argument("--rows", type=_taxels, default=16, metavar="R", help="rows along the jaw, 1..64 (default 16)")
    p.add_argument("--cols", type=_taxels, default=8, metavar="C", help="columns across the jaw, 1..64 (default 8)")
    p.add_argument("--rate", type=_rate, default=1000.0, metavar="HZ", help="frame rate, 1..10000 Hz (default 1000)")
    p.add_argument("--tissue", default=None, metavar="NAME|FILE",
                   help="the shipped phantom NAME or phantom FILE the simulated jaw grasps "
                        "(default liver-with-tumour, grasped in healthy liver)")
    p.add_argument("--position-mm", type=_position, nargs=2, default=None, metavar=("X", "Y"),
                   help="jaw centre in tissue coordinates, mm (default: the phantom's middle; for the "
                        "default tissue (45, 15), clear of its tumour)")
    p.add_argument("--force-n", type=_force, default=DEFAULT_FORCE_N, metavar="F",
                   help=f"grasp force of the jaw, 0..{MAX_FORCE_N:g} N (default {DEFAULT_FORCE_N:g}; "
                        "the overforce alarm is at 12 N)")
    p.add_argument("--vibration-n", type=_force, default=DEFAULT_VIBRATION_N, metavar="A",
                   help=f"10 Hz vibration amplitude during the hold, N (default {DEFAULT_VIBRATION_N:g}, "
                        "at most --force-n)")
    p.add_argument("--hold", action="store_true",
                   help="close once and hold vibrating, instead of repeating grasps (a receiver that "
                        "connects later then sees the jaw already closed: no force, no reading)")
    p.add_argument("--synthetic", action="store_true",
                   help="stream the protocol's test pattern instead of the simulator (docs/protocol.md): "
                        "every taxel vibrating about zero, --force-n spread over the array")
    p.add_argument("--fault", type=_fault, action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable); see below")
    p.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N",
                   help="seed of the noise and the faults, >= 0 (default 0)")
    p.set_defaults(handler=run)


def _check(args) -> None:
    """The options that do not fit together (before anything is made)."""
    from devices.errors import InvalidValueError

    if args.vibration_n > args.force_n:
        raise InvalidValueError(f"--vibration-n {args.vibration_n:g} must not exceed --force-n {args.force_n:g}")
    if args.synthetic and (args.tissue is not None or args.position_mm is not None or args.hold):
        raise InvalidValueError("--synthetic streams the test pattern: it takes no --tissue, "
                                "--position-mm or --hold")


def _generator(args, info):
    """What the emulated sensor streams: the tissue simulator (or the test pattern), checked."""
    from devices.errors import InvalidValueError

    if args.synthetic:
        from devices.emulator import SyntheticGenerator
        from sim.defaults import device_config

        # the pattern's vibration, in counts of the total film, spreads --force-n over the array
        per_count_n = float(device_config().newtons_per_count[..., 1].mean())
        amplitude = args.force_n / info.taxels / per_count_n
        return SyntheticGenerator(info, amplitude_counts=min(amplitude, 30000.0), seed=args.seed)
    from app.choices import DEFAULT_TISSUE, DEFAULT_TISSUE_POSITION_MM
    from sim.forward import tissue_generator
    from sim.grasp import GraspProfile

    if args.hold:
        profile = GraspProfile.hold_and_vibrate(target_force_n=args.force_n, vibration_n=args.vibration_n)
    else:
        profile = GraspProfile(target_force_n=args.force_n, vibration_n=args.vibration_n)
    name = args.tissue or DEFAULT_TISSUE
    position = None if args.position_mm is None else tuple(args.position_mm)
    if position is None and args.tissue is None:
        position = DEFAULT_TISSUE_POSITION_MM
    simulator = tissue_generator(name, info, seed=args.seed, position_mm=position, profile=profile)
    if not simulator.contact().any():
        x, y = simulator.position_mm
        size = simulator.phantom.size_mm
        raise InvalidValueError(f"--position-mm {x:g} {y:g}: the jaw touches no tissue of "
                                f"{simulator.phantom.name} (it spans 0..{size[0]:g} x 0..{size[1]:g} mm)")
    return simulator


def run(args) -> int:
    from devices.pty_link import PtyLink

    _check(args)
    # The port first, before numpy and the simulator load (a tissue takes seconds to build):
    # a recorder started a moment later finds it, and waits for the first HELLO.
    link = PtyLink(args.link)
    emulator = None
    with _EndOnSignal(link) as signals:
        try:
            with signals.held():  # a signal now waits until the link is whole, then removes it
                link.open()
            print(f"palpate emulate: {args.rows}x{args.cols} at {args.rate:g} Hz on {args.link} "
                  f"-> {link.slave_path} (Ctrl-C to stop)", flush=True)
            from devices.emulator import Emulator, default_info
            from sim.defaults import device_info_like

            # The shipped device file's ADC scales and pitch, so that the pipeline's film
            # sensitivities apply to what the emulator streams; rows, cols, rate from the flags.
            info = device_info_like(default_info(args.rows, args.cols, args.rate))
            generator = _generator(args, info)
            emulator = Emulator(link, generator, faults=args.fault, seed=args.seed)
            emulator.start()
            signals.streaming()
            print(f"palpate emulate: streaming {_what(args, generator)}", flush=True)
            _serve(args, emulator, signals.stop)
        finally:
            if emulator is not None:
                emulator.stop()
            link.close()
    print(f"palpate emulate: sent {emulator.frames_sent} frames"
          f"{f', lost {emulator.packets_dropped} packets nobody read' if emulator.packets_dropped else ''}",
          file=sys.stderr)
    if signals.stop.is_set():
        print("palpate emulate: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


class _EndOnSignal:
    """Ctrl-C and SIGTERM from before the link exists to the end: the link always goes, exit 130.

    While the emulator starts (imports, a tissue simulator building: seconds) a
    signal removes the link and exits at once, raising nothing: a KeyboardInterrupt
    raised inside an import of numpy or scipy makes CPython 3.11 end the process by
    SIGINT (exit -2) even after it was caught, and a kill should not wait for a
    simulator to build. Nothing is lost: the emulator writes no files. Once it
    streams, the first signal sets ``stop`` and the serve loop ends cleanly; a
    second one ends it at once.
    """

    _SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, link) -> None:
        self._link = link
        self._streaming = False
        self.stop = threading.Event()
        self._previous: dict = {}

    def __enter__(self) -> _EndOnSignal:
        self._previous = {sig: signal.signal(sig, self._on_signal) for sig in self._SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """Signals wait (blocked) within the block: one that came in is handled after it."""
        signal.pthread_sigmask(signal.SIG_BLOCK, self._SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, self._SIGNALS)

    def streaming(self) -> None:
        """From now on the first signal asks the serve loop to stop."""
        self._streaming = True

    def _on_signal(self, signum, frame) -> None:  # noqa: ARG002 - signal API
        if self._streaming and not self.stop.is_set():
            self.stop.set()
            return
        self._link.remove_link()
        os.write(sys.stderr.fileno(), b"palpate emulate: interrupted\n")
        os._exit(EXIT_INTERRUPTED)


def _what(args, generator) -> str:
    """What streams, in a few words (the second line the command prints)."""
    if args.synthetic:
        return f"the synthetic test pattern ({args.force_n:g} N over the array)"
    x, y = generator.position_mm
    grasps = "held" if args.hold else "repeating"
    return (f"simulated {generator.phantom.name} at ({x:g}, {y:g}) mm, {grasps} grasps of "
            f"{args.force_n:g} N with a {args.vibration_n:g} N 10 Hz vibration")


def _serve(args, emulator, stop: threading.Event) -> None:
    """Stream until --duration or ``stop`` (Ctrl-C, SIGTERM); an emulator error ends it."""
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        stop.wait(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
        if emulator.error is not None:
            raise emulator.error
