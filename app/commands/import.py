"""``palpate import``: a log of frames another program wrote (a Tekscan ASCII movie, CSV frames)."""

from __future__ import annotations

import sys

from app.commands._logtools import metadata_args

FORMATS = ("tekscan-ascii", "csv", "ros2")
IMPORT_EVENT = "import"
COUNTS_HEADROOM = 30000  # the largest value of a movie becomes about this many counts (int16 holds 32767)


def register(sub) -> None:
    p = sub.add_parser(
        "import",
        help="make a log of frames another program wrote (a Tekscan ASCII movie, CSV frames)",
        description=(
            "Read FILE and write a Palpate log (.mcap) of its frames, with the device file that describes "
            "them embedded, so that info, analyze, export, replay and the window read it as any log. "
            "tekscan-ascii: a movie exported as ASCII by Tekscan's software (its header's ROWS, COLS, "
            "ROW_SPACING, COL_SPACING, SECONDS_PER_FRAME and UNITS; B for a blank sensel, counted 0 "
            "and listed in the log's import event): a force-only sensor, DC coupled, whose device file is "
            "made from the header (pressure units and the spacing give newtons; raw units need "
            "--newtons-per-count). csv: frames as `palpate export --per frame` writes them, read with "
            "--device-file (default: the shipped one): export and import give back the same frames. ros2: "
            "a ROS 2 bag directory as `palpate export --ros2` writes it (docs/ros2.md): its /palpate/frames, "
            "with the device and calibration files it carries (or --device-file) and the log's events "
            "(markers, jaw gaps, states). A "
            "malformed file is one line naming its line; nothing is written then."
        ),
    )
    p.add_argument("file", metavar="FILE", help="the file to import")
    p.add_argument("--format", required=True, choices=FORMATS, help="what FILE is")
    p.add_argument("--out", required=True, metavar="LOG", help="the log to write (.mcap; never written over)")
    p.add_argument("--device-file", default=None, metavar="FILE",
                   help="the device the frames are from (csv: default the shipped one; tekscan-ascii: default "
                        "one made from the movie's header)")
    p.add_argument("--newtons-per-count", type=_positive, default=None, metavar="N",
                   help="tekscan-ascii in raw units: the force on a sensel of one raw count (N)")
    metadata_args(p)
    p.set_defaults(handler=run)


def _positive(text: str) -> float:
    import argparse
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0 < v <= 1e6):
        raise argparse.ArgumentTypeError(f"must be a number of newtons in (0, 1e6], got {text!r}")
    return v


def run(args) -> int:
    from pathlib import Path

    from app.commands._common import sigterm_as_interrupt
    from devices.outpath import atomic_output, check_output_path

    out = check_output_path(args.out, "--out")
    if not (Path(args.file).is_dir() if args.format == "ros2" else Path(args.file).is_file()):
        raise FileNotFoundError(2, "no such bag directory" if args.format == "ros2" else "no such file", args.file)
    with sigterm_as_interrupt():
        plan = {"tekscan-ascii": _tekscan, "csv": _csv, "ros2": _ros2}[args.format](args)
        with atomic_output(out) as tmp:  # a malformed file found mid-way leaves no log behind
            frames, duration_s = _write(tmp, plan, args)
    from app.library import index_written_log

    index_written_log(out, prog="palpate import", trial=args.trial, operator=args.operator, note=args.note)
    print(f"palpate import: wrote {frames} frames ({duration_s:.3f} s) from {args.file} ({plan['what']}) to {out}")
    for warning in plan["warnings"]:
        print(f"palpate import: warning: {warning}", file=sys.stderr)
    return 0


def _tekscan(args) -> dict:
    """The movie's device (from its header, or --device-file), its scale to counts, and its blocks."""
    import math
    from pathlib import Path

    import numpy as np

    from devices.errors import InvalidValueError
    from devices.imports import tekscan
    from devices.types import FrameBlock

    movie = tekscan.read_header(args.file)
    peak = 0.0
    count = 0
    for _n, values in tekscan.frames(movie):  # pass 1: checked whole before anything is written
        peak = max(peak, float(np.abs(values).max()))
        count += 1
    if count == 0:
        raise InvalidValueError(f"tekscan file {args.file}: no frames after its header")
    per_unit_n = movie.newtons_per_unit()
    if movie.kind == "raw":
        if args.newtons_per_count is None and args.device_file is None:
            raise InvalidValueError(f"tekscan file {args.file}: UNITS {movie.units or '(none)'} are the sensor's "
                                    "raw counts: give the force of one count with --newtons-per-count N (or a "
                                    "--device-file)")
        units_per_count = 1.0
    else:
        units_per_count = _nice(peak / COUNTS_HEADROOM) if peak > 0 else 1.0
    rate_hz = 1.0 / movie.seconds_per_frame
    pitch_mm = math.sqrt(movie.sensel_area_mm2)
    if args.device_file is not None:
        from feedback.device_config import load_device_config

        device = load_device_config(args.device_file)
        info = device.info
        if info.shape != (movie.rows, movie.cols, 1):
            raise InvalidValueError(f"--device-file {args.device_file}: describes {info.rows} x {info.cols} x "
                                    f"{info.films}, the movie is {movie.rows} x {movie.cols} x 1 (a force-only sensor)")
        toml = Path(args.device_file).read_bytes()
    else:
        import tomllib

        from feedback.device_config import parse_device_config

        npc = (args.newtons_per_count if movie.kind == "raw" else units_per_count * per_unit_n)
        name = f"tekscan-{movie.sensor}" if movie.sensor else "tekscan"
        text = _device_file(movie, name[:64], rate_hz, pitch_mm, npc, units_per_count)
        # the file the log embeds is checked as any device file is read back
        info = parse_device_config(tomllib.loads(text), f"the device file made from {args.file}").info
        toml = text.encode()
    if abs(info.sample_rate_hz - rate_hz) > 1e-6 * rate_hz:
        raise InvalidValueError(f"--device-file {args.device_file}: {info.sample_rate_hz:g} Hz, the movie's "
                                f"SECONDS_PER_FRAME is {movie.seconds_per_frame:g} s ({rate_hz:g} Hz)")

    def blocks():
        batch, numbers = [], []
        first = None
        for number, values in tekscan.frames(movie):
            first = number if first is None else first
            batch.append(np.rint(values / units_per_count))
            numbers.append(number - first)
            if len(batch) == 500:
                yield _tekscan_block(info, batch, numbers, movie.seconds_per_frame)
                batch, numbers = [], []
        if batch:
            yield _tekscan_block(info, batch, numbers, movie.seconds_per_frame)

    def _tekscan_block(info, batch, numbers, spf):
        counts = np.clip(np.stack(batch), -32768, 32767).astype(np.int16)[..., None]
        idx = np.asarray(numbers, np.int64)
        t_s = idx * spf
        return FrameBlock(info, counts, idx.astype(np.uint32), np.rint(t_s * 1e6).astype(np.uint64), t_s)

    warnings = []
    if movie.kind == "raw" and args.device_file is None:
        warnings.append(f"UNITS {movie.units or '(none)'}: forces are {args.newtons_per_count:g} N per raw count, "
                        "as --newtons-per-count says (Tekscan's calibration is not in the file)")

    def describe() -> dict:
        blank = np.argwhere(movie.blank)
        return {"format": "tekscan-ascii", "file": str(args.file), "sensor": movie.sensor, "units": movie.units,
                "units_per_count": units_per_count, "rows": movie.rows, "cols": movie.cols,
                "row_spacing_mm": movie.row_spacing_mm, "col_spacing_mm": movie.col_spacing_mm,
                "seconds_per_frame": movie.seconds_per_frame,
                "blank_sensels": len(blank), "blank": blank[:4096].tolist()}

    what = (f"tekscan-ascii: {movie.rows} x {movie.cols} sensels of {movie.row_spacing_mm:g} x "
            f"{movie.col_spacing_mm:g} mm, {rate_hz:g} frames/s, {movie.units or 'raw'}")
    return {"info": info, "toml": toml, "blocks": blocks, "describe": describe, "what": what,
            "warnings": warnings, "source": f"import:tekscan-ascii:{args.file}"}


def _nice(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at least ``x``."""
    import math

    k = math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * 10 ** k >= x * (1 - 1e-12):
            return m * 10.0 ** k
    return 10.0 ** (k + 1)  # pragma: no cover


def _device_file(movie, device_id: str, rate_hz: float, pitch_mm: float, newtons_per_count: float,
                 units_per_count: float) -> str:
    """The device file of an imported movie: force-only, DC coupled, one count = ``newtons_per_count`` N
    (a film of 1 mV/N whose ADC counts ``newtons_per_count`` mV: newtons per count = volts per count /
    (mV/N / 1000))."""
    return (f"# made by palpate import from {movie.path.name}: a Tekscan {movie.sensor or 'sensor'} movie in "
            f"{movie.units or 'raw counts'},\n# {units_per_count:g} {movie.units or 'raw'} per count, "
            f"sensels {movie.row_spacing_mm:g} x {movie.col_spacing_mm:g} mm: {newtons_per_count:.6g} N per count\n"
            'schema = "palpate-device-1"\n'
            f'[device]\nid = "{device_id}"\nrows = {movie.rows}\ncols = {movie.cols}\nfilms = 1\n'
            f"pitch_mm = {pitch_mm!r}\nsample_rate_hz = {rate_hz!r}\n"
            f"volts_per_count = [{newtons_per_count * 1e-3!r}]\n"
            "[films]\nforce_mv_per_n = 1.0\n"
            '[amplifier]\ncoupling = "dc"\n')


def _csv(args) -> dict:
    """CSV frames and the device they are of (--device-file, or the shipped one if its shape is theirs)."""
    from pathlib import Path

    from devices.errors import InvalidValueError
    from devices.imports import csv_frames
    from feedback.device_config import DEFAULT_DEVICE, load_device_config

    rows, cols, films, lsl = csv_frames.shape_of(args.file)
    path = Path(args.device_file) if args.device_file is not None else DEFAULT_DEVICE
    device = load_device_config(path)
    if args.device_file is None and device.info.shape != (rows, cols, films):
        raise InvalidValueError(f"csv file {args.file}: {rows} x {cols} x {films} counts, not the shipped device "
                                f"({device.rows} x {device.cols} x {device.info.films}): give its --device-file")
    count = sum(len(b) for b in csv_frames.blocks(args.file, device.info))  # pass 1: checked whole
    if count == 0:
        raise InvalidValueError(f"csv file {args.file}: no frames after its header")

    def describe() -> dict:
        return {"format": "csv", "file": str(args.file), "rows": rows, "cols": cols, "films": films,
                "lsl_time_s": lsl}

    return {"info": device.info, "toml": path.read_bytes(), "blocks": lambda: csv_frames.blocks(args.file, device.info),
            "describe": describe, "what": f"csv: {rows} x {cols} x {films} counts", "warnings": [],
            "source": f"import:csv:{args.file}"}


def _ros2(args) -> dict:
    """A bag's frames (their stamps as the log's clock), its device and calibration and the log's events."""
    from pathlib import Path

    import numpy as np

    from app.ros2_bag import read_bag
    from devices.types import FrameBlock

    bag = read_bag(args.file, Path(args.device_file).read_bytes() if args.device_file else None)
    info, t_s = bag["info"], bag["t_s"]
    seq = np.rint(t_s * info.sample_rate_hz).astype(np.int64)  # a gap in the stamps is a gap in seq
    gaps = bag["jaw_gap_mm"]

    def blocks():
        cuts = sorted({int(np.searchsorted(t_s, t, "right")) for t, _ in bag["events"]} | {len(t_s)})
        a = 0
        for b in cuts:  # blocks end where an event falls, so each is written after its frame
            for lo in range(a, b, 500):
                hi = min(lo + 500, b)
                yield FrameBlock(info, bag["counts"][lo:hi], (seq[lo:hi] % 2**32).astype(np.uint32),
                                 np.rint(t_s[lo:hi] * 1e6).astype(np.uint64), t_s[lo:hi].copy(),
                                 jaw_gap_mm=None if gaps is None else gaps[lo:hi].copy())
            a = b

    def describe() -> dict:
        return {"format": "ros2", "file": str(args.file), "frames": len(t_s), "device": bag["device_source"],
                "events": len(bag["events"])}

    return {"info": info, "toml": bag["toml"], "calibration_toml": bag["calibration_toml"], "blocks": blocks,
            "events": bag["events"], "describe": describe, "source": f"import:ros2:{args.file}",
            "what": f"ros2: {len(t_s)} frames of {info.rows} x {info.cols} x {info.films} counts", "warnings": []}


def _write_events(w, events: list, before_s: float) -> None:
    """The plan's events earlier than ``before_s`` (s from the first frame), at the newest frame written."""
    while events and events[0][0] < before_s:
        _, e = events.pop(0)
        data = {k: v for k, v in e.items() if k not in ("kind", "text", "log_time_s")}
        w.write_event(e["kind"], str(e.get("text", "")), at_newest_frame=True, **data)


def _write(tmp, plan: dict, args) -> tuple[int, float]:
    import dataclasses
    import math
    import time

    from app.library.entry import SESSION_EVENT, session_event_data
    from devices.log import CALIBRATION_ATTACHMENT, DEVICE_ATTACHMENT, LogWriter
    from feedback.calibration import default_calibration_path

    calibration = plan.get("calibration_toml") or default_calibration_path().read_bytes()
    attachments = {DEVICE_ATTACHMENT: ("application/toml", plan["toml"]),
                   CALIBRATION_ATTACHMENT: ("application/toml", calibration)}
    events = list(plan.get("events", []))  # (time s from the first frame, data): after their frame
    base = time.monotonic()  # the frames' own times from now: the log's clock starts at the import
    frames = 0
    with open(tmp, "wb") as stream, LogWriter(tmp, plan["info"], source=plan["source"], attachments=attachments,
                                               fsync=False, stream=stream) as w:
        session = session_event_data(args.trial, args.operator, args.note)
        if session:
            w.write_event(SESSION_EVENT, "session metadata", **session)
        first = None
        for block in plan["blocks"]():
            first = float(block.host_time_s[0]) if first is None else first
            _write_events(w, events, before_s=float(block.host_time_s[0]) - first)
            w.write_block(dataclasses.replace(block, host_time_s=block.host_time_s - first + base))
            frames += len(block)
        _write_events(w, events, before_s=math.inf)
        w.write_event(IMPORT_EVENT, f"imported from {args.file}", at_newest_frame=True, **plan["describe"]())
        duration_s = w.duration_s
    return frames, duration_s
