"""``palpate simulate``: record the simulator grasping a phantom into a Palpate log (MCAP)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from app.commands._common import finite_arg, seed_arg, stop_on_signal
from app.commands._logtools import metadata_args

MAX_DURATION_S = 3600.0
MAX_FORCE_N = 1000.0  # far above any grasp (tissue damage starts at ~15-37 N); keeps counts finite
MAX_POSITION_MM = 1e6

_duration = finite_arg(0.0, MAX_DURATION_S, lo_open=True, what="s")
_force = finite_arg(0.0, MAX_FORCE_N, what="N")
_position = finite_arg(-MAX_POSITION_MM, MAX_POSITION_MM, what="mm")


def _sensor_fault(text: str):
    import argparse

    from devices.errors import InvalidValueError
    from devices.sensor_faults import SensorFault

    try:
        return SensorFault.parse(text)
    except InvalidValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="record the tissue simulator grasping a phantom into a log",
        description=(
            "Simulate the grasper jaw on a tissue phantom (a shipped name or a phantom TOML file) "
            "with its centre at --position-mm in tissue coordinates, and record the frames into "
            "a Palpate log (MCAP) that `palpate info`, `analyze` and replay read. By default the "
            "jaw repeats grasp cycles (close, squeeze, hold with a 10 Hz vibration, release); "
            "--hold closes once and holds vibrating. Runs as fast as possible unless --realtime."
        ),
    )
    p.add_argument("--tissue", required=True, metavar="NAME|FILE",
                   help="shipped phantom (e.g. liver-with-tumour, rubber-sample-1) or a phantom TOML file")
    p.add_argument("--position-mm", required=True, type=_position, nargs=2, metavar=("X", "Y"),
                   help="jaw centre in tissue coordinates (x along the jaw, y across it), mm")
    p.add_argument("--duration", type=_duration, default=5.0, metavar="S",
                   help=f"simulated seconds to record, up to {MAX_DURATION_S:g} (default 5)")
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N", help="noise seed, >= 0 (default 0)")
    p.add_argument("--realtime", action="store_true", help="pace the simulation in real time")
    p.add_argument("--out", required=True, metavar="LOG", help="log file to write (a new *.mcap file)")
    p.add_argument("--force-n", type=_force, default=6.0, metavar="F",
                   help=f"target jaw force, 0..{MAX_FORCE_N:g} N (default 6)")
    p.add_argument("--vibration-n", type=_force, default=1.5, metavar="A",
                   help="10 Hz vibration amplitude during the hold, N (default 1.5; 0 for none)")
    p.add_argument("--hold", action="store_true", help="close once and hold (vibrating) instead of cycling")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="simulate the device this device file describes: its array, ADC, films and face "
                        "(pitch, pillars, annuli); default the shipped 16x8 device")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration the log's alerts use and embed (default: the shipped one for the "
                        "shipped device; none for another device file)")
    p.add_argument("--fault", type=_sensor_fault, action="append", default=[], metavar="SPEC",
                   help="inject a sensor fault (repeatable), KIND[=VALUE]:ROW,COL[,FILM][@EVERY_S][+AT_S][~RAMP_S] "
                        "as palpate emulate's (dead, stuck, noisy, gain, drift, intermittent, crosstalk); "
                        "each is written into the log as a sensor_fault event: the truth")
    metadata_args(p)
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of a line")
    p.set_defaults(handler=run)


def run(args) -> int:
    with stop_on_signal() as stop:  # Ctrl-C or a kill stops between writes: the log closes cleanly
        return _run(args, stop)


def _run(args, stop) -> int:
    from app.commands._logtools import AlertEvents
    from app.library import index_written_log
    from app.library.entry import SESSION_EVENT, session_event_data
    from app.sensor_watch import SensorWatch
    from devices.errors import InvalidValueError
    from devices.log import DEVICE_ATTACHMENT, FILES_METADATA, LogWriter
    from devices.outpath import check_log_path
    from devices.sensor_faults import SENSOR_FAULT_EVENT, FaultedGenerator
    from feedback.calibration import load_calibration
    from feedback.pipeline import Pipeline
    from sim import defaults
    from sim.forward import TissueSimulator
    from sim.grasp import GraspProfile
    from sim.phantoms import load_phantom
    from sim.pipeline_files import PipelineFiles
    from sim.source import SimulatedSource

    check_log_path(args.out, "--out")
    phantom = load_phantom(args.tissue)
    if args.vibration_n > args.force_n:
        raise InvalidValueError(f"--vibration-n {args.vibration_n:g} must not exceed --force-n {args.force_n:g}")
    if args.hold:
        profile = GraspProfile.hold_and_vibrate(target_force_n=args.force_n, vibration_n=args.vibration_n)
    else:
        profile = GraspProfile(target_force_n=args.force_n, vibration_n=args.vibration_n)
    x_mm, y_mm = args.position_mm
    device_path = defaults.device_path() if args.device_file is None else Path(args.device_file)
    config = defaults.device_config(args.device_file)  # a bad device file is one line naming it
    simulator = TissueSimulator.for_device(phantom, args.device_file, profile=profile, seed=args.seed,
                                           position_mm=(x_mm, y_mm))
    info = simulator.info
    if not simulator.contact().any():
        raise InvalidValueError(
            f"--position-mm {x_mm:g} {y_mm:g}: the jaw touches no tissue of {phantom.name} "
            f"(it spans 0..{phantom.size_mm[0]:g} x 0..{phantom.size_mm[1]:g} mm)")
    frames = max(1, int(round(args.duration * info.sample_rate_hz)))
    faults = [f.check(info) for f in args.fault]
    generator = FaultedGenerator(simulator, faults, seed=args.seed) if faults else simulator
    source = SimulatedSource(generator, realtime=args.realtime, max_frames=frames)
    calibration_path = (Path(args.calibration) if args.calibration is not None
                        else defaults.calibration_path() if args.device_file is None else None)
    # checked before anything is written; the files the log embeds are what its sensor is checked against
    files = PipelineFiles.load(device_path, calibration_path) if calibration_path is not None else None
    curve = files.curve if files is not None else load_calibration(None)
    if calibration_path is None:
        print(f"palpate simulate: no calibration for device file {args.device_file}: the log embeds none "
              "and its alert events use the shipped one (make one with palpate calibrate)", file=sys.stderr)
    if files is not None:  # the files the pipeline reads with, and where they came from (info, analyze)
        attachments, origins = files.attachments(), files.metadata()
    else:
        attachments, origins = {}, {}
        if device_path is not None and device_path.is_file():
            attachments[DEVICE_ATTACHMENT] = ("application/toml", device_path.read_bytes())
            origins[DEVICE_ATTACHMENT] = str(device_path)
    writer = LogWriter(args.out, simulator.info, source=f"palpate simulate {phantom.name}",
                       attachments=attachments, metadata={FILES_METADATA: origins} if origins else None)
    alerts = AlertEvents(Pipeline(config, curve), writer.write_event, SensorWatch(files))
    reason = "finished"
    told = 0
    session = session_event_data(args.trial, args.operator, args.note)
    try:
        if session:
            writer.write_event(SESSION_EVENT, "session metadata", **session)
        writer.write_event(
            "simulation", f"simulated {phantom.name} at ({x_mm:g}, {y_mm:g}) mm",
            tissue=phantom.name, tissue_source=phantom.source, position_mm=[x_mm, y_mm],
            seed=args.seed, profile=_profile_dict(profile), realtime=bool(args.realtime))
        for f in faults:  # the truth the health checks are scored against (docs/recording.md)
            writer.write_event(SENSOR_FAULT_EVENT, f"sensor fault {f.describe(info)}", **f.truth(info))
        told = len(alerts.opened(info))
        for text in alerts.watch.warnings:
            print(f"palpate simulate: warning: {text}", file=sys.stderr)
        source.start()
        while True:
            block = source.read(timeout=0.2)
            if block is not None:
                writer.write_block(block)
                alerts.block(block)
            for change in source.state_changes():
                writer.write_event("state", change.reason or change.state.value, at_newest_frame=True,
                                   state=change.state.value)
            writer.maybe_flush()
            if stop.is_set():
                raise KeyboardInterrupt
            if block is None and source.finished:
                break
        if source.error is not None:
            raise source.error
    except KeyboardInterrupt:
        reason = "interrupted"
        raise
    finally:
        source.stop()
        while (block := source.read()) is not None:
            writer.write_block(block)
            alerts.block(block)
        for change in source.state_changes():
            writer.write_event("state", change.reason or change.state.value, at_newest_frame=True,
                               state=change.state.value)
        alerts.close()
        writer.close(source.stats, reason=reason)
        index_written_log(args.out, prog="palpate simulate", **session)
        for text in alerts.watch.warnings[told:]:  # asked while it ran (a gain that moved)
            print(f"palpate simulate: warning: {text}", file=sys.stderr)
    summary = {"out": str(args.out), "tissue": phantom.name, "position_mm": [x_mm, y_mm],
               "seed": args.seed, "frames": writer.frames, "duration_s": writer.duration_s,
               "rows": info.rows, "cols": info.cols, "sample_rate_hz": info.sample_rate_hz,
               "alerts_raised": alerts.raised, "alerts_cleared": alerts.cleared,
               "sensor_faults": [f.truth(info) for f in faults]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"palpate simulate: wrote {writer.frames} frames ({writer.duration_s:.3f} s) of "
              f"{phantom.name} at ({x_mm:g}, {y_mm:g}) mm to {args.out}, with {alerts.raised} alerts "
              f"raised and {alerts.cleared} cleared", file=sys.stdout)
    return 0


def _profile_dict(profile) -> dict:
    from dataclasses import asdict

    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(profile).items()}
