"""``palpate emulate``: a protocol-v1 sensor on a pty, for running Palpate without hardware."""

from __future__ import annotations

import argparse
import sys
import time

from app.commands._common import finite_arg, int_arg, seed_arg, sigterm_as_interrupt

_positive = finite_arg(0.0, lo_open=True)
_taxels = int_arg(1, 64)  # the protocol's range (docs/protocol.md)
_rate = finite_arg(1.0, 10000.0, what="Hz")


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
            "in real time (HELLO first and twice a second, then FRAMEs; with --tissue also JAW packets "
            "of the simulated jaw gap), from the built-in synthetic generator or a simulated tissue. "
            "Runs until Ctrl-C or --duration. Faults can be injected for tests and demos."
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
                   help="stream the tissue simulator on a shipped phantom NAME or a phantom FILE "
                        "(jaw at the phantom's middle, grasping again and again as palpate simulate does: "
                        "lift, close, squeeze at 6 N with a 10 Hz vibration, release) instead of "
                        "the synthetic generator")
    p.add_argument("--fault", type=_fault, action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable); see below")
    p.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N",
                   help="seed of the noise and the faults, >= 0 (default 0)")
    p.set_defaults(handler=run)


def _tissue_generator(name: str, info, seed: int = 0):
    """A FrameGenerator for simulated tissue ``name`` (a shipped phantom or a phantom file).

    Repeating grasps, not one held grasp: a host that connects at any time sees
    the jaw touch the tissue (its force and thickness start there: a load the
    films never saw change is invisible to them).
    """
    from sim.forward import tissue_generator
    from sim.grasp import GraspProfile

    return tissue_generator(name, info, seed=seed, profile=GraspProfile())


def run(args) -> int:
    from devices.pty_link import PtyLink

    # The port first, before numpy and the simulator load (a tissue takes seconds to build):
    # a recorder started a moment later finds it, and waits for the first HELLO.
    link = PtyLink(args.link)
    with sigterm_as_interrupt():  # a kill (not only Ctrl-C) also removes the link
        emulator = None
        try:  # the link made inside: a kill at any moment after it still removes it
            link.open()
            print(f"palpate emulate: {args.rows}x{args.cols} at {args.rate:g} Hz on {args.link} "
                  f"-> {link.slave_path} (Ctrl-C to stop)", flush=True)
            from devices.emulator import Emulator, SyntheticGenerator, default_info
            from sim.defaults import device_info_like

            # The shipped device file's ADC scales and pitch, so that the pipeline's film
            # sensitivities apply to what the emulator streams; rows, cols, rate from the flags.
            info = device_info_like(default_info(args.rows, args.cols, args.rate))
            generator = (_tissue_generator(args.tissue, info, args.seed) if args.tissue
                         else SyntheticGenerator(info, seed=args.seed))
            emulator = Emulator(link, generator, faults=args.fault, seed=args.seed)
            emulator.start()
            _serve(args, emulator)
        finally:
            if emulator is not None:
                emulator.stop()
            link.close()
    print(f"palpate emulate: sent {emulator.frames_sent} frames"
          f"{f', lost {emulator.packets_dropped} packets nobody read' if emulator.packets_dropped else ''}",
          file=sys.stderr)
    return 0


def _serve(args, emulator) -> None:
    """Stream until --duration or Ctrl-C; an emulator error ends it."""
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while deadline is None or time.monotonic() < deadline:
        time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
        if emulator.error is not None:
            raise emulator.error
