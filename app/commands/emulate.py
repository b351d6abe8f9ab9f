"""``palpate emulate``: a sensor on a pty (protocol v1, or the board a device file's ``[wire]`` describes)."""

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
    from devices.faults import parse_fault

    try:
        return parse_fault(text)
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
            "at (45, 15) mm, clear of its tumour) in repeating grasps of --force-n newtons (a few "
            "newtons: no overforce unless asked for), or with --synthetic the protocol's test "
            "pattern. With --device-file the sensor is that file's (its shape, films, rate, scales "
            "and face: pitch, pillars, annuli) and it sends what the file's [wire] section "
            "describes: protocol v1, text lines or binary frames (docs/protocol.md). "
            "Runs until Ctrl-C or --duration. Faults can be injected for tests and demos."
        ),
        epilog=(
            "fault syntax KIND[=VALUE][@EVERY_S][+AT_S]: bitflip=N, drop=N (bytes), garbage=N (bytes), "
            "stall=S, disconnect=S (down for S seconds, then a new pty at the same link), status=CODE "
            "(protocol v1 only); "
            "e.g. --fault bitflip=2@0.5 --fault disconnect=1@10+5. "
            "Sensor faults of one taxel's film(s), KIND[=VALUE]:ROW,COL[,FILM][+AT_S][~RAMP_S] (rows and "
            "columns from 0, FILM rigid/total, all when left out; ~RAMP_S a slow onset): dead[=zero|rail], "
            "stuck[=COUNTS], noisy[=RMS counts], gain[=FACTOR], drift[=COUNTS_PER_S], "
            "intermittent[=FRACTION][@PERIOD_S], crosstalk[=COUPLING] (from the next column); "
            "e.g. --fault gain=1.4:3,5,rigid+20~30 --fault dead:0,0. Each is announced at its onset "
            "(stdout, and a STATUS 25 on protocol v1, which record logs: the truth)"
        ),
    )
    p.add_argument("--link", required=True, metavar="PATH", help="where to link the pty (e.g. /tmp/palpate-sensor)")
    p.add_argument("--rows", type=_taxels, default=None, metavar="R", help="rows along the jaw, 1..64 (default 16)")
    p.add_argument("--cols", type=_taxels, default=None, metavar="C", help="columns across the jaw, 1..64 (default 8)")
    p.add_argument("--rate", type=_rate, default=None, metavar="HZ", help="frame rate, 1..10000 Hz (default 1000)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="be the board this device file describes (shape, films, rate, scales) and send what "
                        "its [wire] section says: protocol v1, text or binary (not with --rows, --cols, --rate)")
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

    if args.device_file is not None:
        given = [f"--{k}" for k in ("rows", "cols", "rate") if getattr(args, k) is not None]
        if given:
            raise InvalidValueError(f"{', '.join(given)}: the device file {args.device_file} gives the shape and "
                                    "rate; give one or the other")
    else:
        args.rows = 16 if args.rows is None else args.rows
        args.cols = 8 if args.cols is None else args.cols
        args.rate = 1000.0 if args.rate is None else args.rate
    if args.vibration_n > args.force_n:
        raise InvalidValueError(f"--vibration-n {args.vibration_n:g} must not exceed --force-n {args.force_n:g}")
    if args.synthetic and (args.tissue is not None or args.position_mm is not None or args.hold):
        raise InvalidValueError("--synthetic streams the test pattern: it takes no --tissue, "
                                "--position-mm or --hold")


def _generator(args, info, device=None):
    """What the emulated sensor streams: the tissue simulator (or the test pattern), checked.

    ``device``: a device file's ``DeviceConfig`` (its own scales and films); a force-only
    device's frames are the total-force film of a two-film stand-in (``OneFilm``).
    """
    from devices.errors import InvalidValueError

    if device is not None and device.force_only:
        return OneFilm(_generator(args, *_two_film_stand_in(device)), info)
    if args.synthetic:
        from devices.emulator import SyntheticGenerator
        from sim.defaults import device_config

        # the pattern's vibration, in counts of the total film, spreads --force-n over the array
        per_count_n = float((device or device_config()).newtons_per_count[..., -1].mean())
        amplitude = args.force_n / info.taxels / per_count_n
        return SyntheticGenerator(info, amplitude_counts=min(amplitude, 30000.0), seed=args.seed)
    from app.choices import DEFAULT_TISSUE_POSITION_MM
    from app.sources import DEFAULT_TISSUE
    from sim.forward import TissueSimulator, face_of, tissue_generator
    from sim.grasp import GraspProfile
    from sim.phantoms import load_phantom

    if args.hold:
        profile = GraspProfile.hold_and_vibrate(target_force_n=args.force_n, vibration_n=args.vibration_n)
    else:
        profile = GraspProfile(target_force_n=args.force_n, vibration_n=args.vibration_n)
    name = args.tissue or DEFAULT_TISSUE
    position = None if args.position_mm is None else tuple(args.position_mm)
    if position is None and args.tissue is None:
        position = DEFAULT_TISSUE_POSITION_MM
    if device is None:
        simulator = tissue_generator(name, info, seed=args.seed, position_mm=position, profile=profile)
    else:
        from sim.films import FilmModel
        simulator = TissueSimulator(load_phantom(name), info, films=FilmModel.from_device(device),
                                    face=face_of(device, info), seed=args.seed, position_mm=position,
                                    profile=profile, encoder_sd_mm=device.gap_sd_mm)
    if not simulator.contact().any():
        x, y = simulator.position_mm
        size = simulator.phantom.size_mm
        raise InvalidValueError(f"--position-mm {x:g} {y:g}: the jaw touches no tissue of "
                                f"{simulator.phantom.name} (it spans 0..{size[0]:g} x 0..{size[1]:g} mm)")
    return simulator


DC_STAND_IN_TAU_S = 1e6  # a DC-coupled sensor, simulated: a high-pass slower than any grasp


def _two_film_stand_in(device):
    """(DeviceInfo, DeviceConfig) of a two-film sensor whose total-force film is ``device``'s one film:
    what the simulator needs to make a force-only sensor's frames (its rigid film is the shipped one's)."""
    import dataclasses
    import math

    from devices.types import DeviceInfo
    from sim.defaults import device_config

    shipped = device_config()
    i = device.info
    info = DeviceInfo(i.rows, i.cols, i.sample_rate_hz, (shipped.info.volts_per_count[0], i.volts_per_count[0]),
                      i.pitch_mm, i.device_id)
    tau_s = DC_STAND_IN_TAU_S if math.isinf(device.tau_s) else device.tau_s
    rigid = float(shipped.rigid_mv_per_n.mean())
    stand_in = dataclasses.replace(device, info=info, rigid_mv_per_n=rigid, tau_s=tau_s, film_tau_s=None, wire=None)
    return info, stand_in


class OneFilm:
    """A force-only sensor's frames from a two-film generator: its total-force film alone."""

    def __init__(self, generator, info) -> None:
        self.inner, self._info = generator, info

    @property
    def info(self):
        return self._info

    def generate(self, n: int):
        return self.inner.generate(n)[..., 1:]

    def last_jaw_gaps_mm(self):
        return self.inner.last_jaw_gaps_mm()

    def frame_cycle(self):
        import numpy as np

        from devices.frame_cycle import FrameCycle

        cycle = self.inner.frame_cycle()
        return None if cycle is None else FrameCycle(self._info, np.ascontiguousarray(cycle.counts[..., 1:]),
                                                     cycle.jaw_gaps_mm)


def _precomputed(generator):
    """What the emulator streams: the generator's frame cycle, made once, when its stream repeats
    (``devices.frame_cycle``: the host then pays for the bytes, not for a simulator); else the generator."""
    from devices.frame_cycle import CycleGenerator

    cycle = generator.frame_cycle() if hasattr(generator, "frame_cycle") else None
    return generator if cycle is None else CycleGenerator(cycle)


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
            what = (f"the board of {args.device_file}" if args.device_file is not None
                    else f"{args.rows}x{args.cols} at {args.rate:g} Hz")
            print(f"palpate emulate: {what} on {args.link} -> {link.slave_path} (Ctrl-C to stop)", flush=True)
            from devices.emulator import Emulator
            info, device, encoder = _device(args)
            generator = _generator(args, info, device)
            link_faults, sensor_faults = _sensor_faults(args, generator, encoder)
            if sensor_faults:
                from devices.sensor_faults import FaultedGenerator
                generator = FaultedGenerator(generator, sensor_faults, seed=args.seed)
            emulator = Emulator(link, _precomputed(generator), encoder=encoder, faults=link_faults, seed=args.seed)
            emulator.start()
            signals.streaming()
            board = "" if device is None else f" as a {device.wire.name} board ({_shape(info)})"
            made = getattr(generator, "generator", generator)  # beneath the sensor faults
            made = made.inner if isinstance(made, OneFilm) else made
            print(f"palpate emulate: streaming {_what(args, made)}{board}", flush=True)
            for f in sensor_faults:
                print(f"palpate emulate: sensor fault {f.describe(info)}", flush=True)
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


def _sensor_faults(args, generator, encoder):
    """(link faults, sensor faults checked against the array); a v1 board announces each sensor fault
    at its onset in a STATUS (``SENSOR_FAULT_STATUS``) that ``palpate record`` logs: the truth."""
    from devices.emulator import SENSOR_FAULT_STATUS
    from devices.faults import Fault, split_faults

    link, sensor = split_faults(args.fault)
    sensor = [f.check(generator.info) for f in sensor]
    if encoder is None or encoder.sends_status:
        link += [Fault("status", SENSOR_FAULT_STATUS, at_s=f.at_s, text="sensor fault " + f.describe(generator.info))
                 for f in sensor]
    return link, sensor


def _device(args):
    """(DeviceInfo, the device file's DeviceConfig or None, the wire's encoder or None: protocol v1)."""
    if args.device_file is None:
        from devices.emulator import default_info
        from sim.defaults import device_info_like

        # The shipped device file's ADC scales and pitch, so that the pipeline's film
        # sensitivities apply to what the emulator streams; rows, cols, rate from the flags.
        return device_info_like(default_info(args.rows, args.cols, args.rate)), None, None
    from devices.errors import InvalidValueError
    from feedback.device_config import load_device_config

    device = load_device_config(args.device_file)
    encoder = device.wire.encoder(device.info)
    if not encoder.sends_status and any(f.kind == "status" for f in args.fault):
        raise InvalidValueError(f"--fault status: {args.device_file} describes a {device.wire.name} board, "
                                "which sends no STATUS messages (only palpate-v1 does)")
    return device.info, device, encoder


def _shape(info) -> str:
    films = "1 film (force only)" if info.force_only else f"{info.films} films"
    return f"{info.rows}x{info.cols}, {films}, {info.sample_rate_hz:g} Hz"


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
