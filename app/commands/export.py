"""``palpate export``: a recording as CSV, per frame (raw counts) or per window (pipeline maps), or as
a ROS 2 bag (``app.ros2_bag``)."""

from __future__ import annotations

import csv
import sys

EXIT_DAMAGED = 1  # the CSV was written, from a log that lost frames


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="write a recording as CSV, per frame (counts) or per window (pipeline output), or as a ROS 2 bag",
        description=(
            "Export a Palpate log to CSV; the first column is t_s, seconds from the log's first frame. "
            "--per frame: one row per frame with its number, sequence number, device time (us), "
            "the LSL time stamp (s, only for a log of an LSL source) and the raw counts of every taxel "
            "and film (palpate import --format csv reads it back). --per window (default): one row per "
            "taxel per pipeline window (at its last frame, also on the device clock) with forces, force "
            "ratio, modulus, interval, class and flag; for a force-only sensor force, pressure and "
            "contact (it has no modulus). --per pose: one row per recorded tool pose (matrix, position, "
            "quaternion, jaw angle). --ros2 OUT: a ROS 2 bag directory (MCAP storage) of standard "
            "messages: frames and maps as sensor_msgs/Image, force as geometry_msgs/WrenchStamped, events "
            "as std_msgs/String JSON, tool poses as geometry_msgs/PoseStamped (docs/ros2.md); palpate import "
            "--format ros2 reads it back. "
            "A damaged or torn log is exported as far as it can be read, with a warning on "
            "standard error and exit status 1."
        ),
    )
    p.add_argument("log", metavar="LOG", help="recording to export (.mcap)")
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("--csv", metavar="OUT", help="CSV file to write")
    out.add_argument("--ros2", metavar="OUT", help="ROS 2 bag to write: a new directory (docs/ros2.md)")
    p.add_argument("--per", choices=("window", "frame", "pose"), default=None,
                   help="CSV: one row per window and taxel (default), one row per frame, or one row per "
                        "recorded tool pose (a log recorded with --pose)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from app.commands._common import sigterm_as_interrupt

    with sigterm_as_interrupt():  # a kill leaves no temporary file behind, as Ctrl-C does
        return _run(args)


def _run(args) -> int:
    if args.ros2 is not None:
        return _ros2(args)
    args.per = args.per or "window"
    from app.commands._logtools import Progress, check_not_the_log, damage_text, open_log
    from devices.outpath import atomic_output, check_output_path

    out = check_output_path(args.csv, "--csv", overwrite=True)
    check_not_the_log(args.csv, args.log, "--csv")
    with open_log(args.log) as rec:
        check = rec.integrity()
        progress = Progress(f"export {rec.path.name}")
        try:
            with atomic_output(out, overwrite=True) as tmp, \
                    open(tmp, "w", newline="", encoding="utf-8") as f:
                rows = {"frame": _frames, "window": _windows, "pose": _poses}[args.per](rec, f, progress)
        finally:
            progress.done()
    print(f"palpate export: wrote {rows} rows ({args.per}) from {args.log} to {out}")
    if not check.intact:
        print(f"palpate export: warning: {damage_text(args.log, check)}; the CSV holds the "
              f"{check.frames} frames that could be read", file=sys.stderr)
        return EXIT_DAMAGED
    return 0


def _ros2(args) -> int:
    from app.commands._logtools import Progress, damage_text, open_log
    from app.ros2_bag import check_bag_path, export_bag

    if args.per is not None:
        raise ValueError("--per applies to --csv only (a ROS 2 bag holds both frames and windows)")
    out = check_bag_path(args.ros2, "--ros2")
    with open_log(args.log) as rec:
        check = rec.integrity()
        progress = Progress(f"export {rec.path.name}")
        try:
            counts = export_bag(rec, out, progress)
        finally:
            progress.done()
    print(f"palpate export: wrote a ROS 2 bag of {counts['/palpate/frames']} frames, {counts['/palpate/map']} "
          f"maps and {counts['/palpate/events']} events from {args.log} to {out}")
    if not check.intact:
        print(f"palpate export: warning: {damage_text(args.log, check)}; the bag holds the "
              f"{check.frames} frames that could be read", file=sys.stderr)
        return EXIT_DAMAGED
    return 0


def _frames(rec, f, progress) -> int:
    import numpy as np

    info = rec.info
    n = 0
    duration = max(rec.duration_s, 1e-9)
    lsl = None  # a log of an LSL source has an lsl_time_s column (known at its first block)
    for block, t_s in rec.blocks():
        k = len(block)
        if lsl is None:
            lsl = block.lsl_time_s is not None
            _frame_header(f, info, lsl)
        ints = np.column_stack([np.arange(n, n + k), block.seq.astype(np.int64),
                                block.device_time_us.astype(np.int64)])
        counts = block.counts.reshape(k, -1).astype(np.int64)
        stamps = ([f",{x:.6f}" for x in block.lsl_time_s.tolist()] if block.lsl_time_s is not None
                  else [",nan"] * k) if lsl else [""] * k
        lines = [f"{t:.6f}," + ",".join(map(str, a)) + x + "," + ",".join(map(str, c))
                 for a, t, x, c in zip(ints.tolist(), t_s.tolist(), stamps, counts.tolist(), strict=True)]
        f.write("\n".join(lines) + "\n")
        n += k
        progress(float(t_s[-1]) / duration)
    if lsl is None:
        _frame_header(f, info, False)
    return n


def _frame_header(f, info, lsl: bool) -> None:
    names = ["t_s", "frame", "seq", "device_time_us"] + (["lsl_time_s"] if lsl else [])
    for r in range(info.rows):
        for c in range(info.cols):
            names += [f"r{r}_c{c}_{film}_counts" for film in info.film_names]
    f.write(",".join(names) + "\n")


def _windows(rec, f, progress) -> int:
    import numpy as np

    from feedback.types import NO_CLASS, Flag
    from sim.analysis import pipeline_for_recording

    pipeline, _sources = pipeline_for_recording(rec)
    names = pipeline.classes.names
    if pipeline.device.force_only:  # forces, pressure and contact: it has no modulus to export
        header = ["force_n", "pressure_kpa", "pressure_contrast", "pressure_contrast_se"]

        def cells(m):
            return [_fmt(m.total_force_n), _fmt(m.pressure_kpa), _fmt(m.pressure_contrast),
                    _fmt(m.pressure_contrast_se)], []
    else:
        header = ["rigid_force_n", "total_force_n", "force_ratio", "modulus_kpa", "lo_kpa", "hi_kpa", "class",
                  "flag", "held_age_s", "apparent", "pressure_contrast", "pressure_contrast_se", "thickness_mm"]

        def cells(m):
            klass = np.asarray(m.class_index).ravel()
            flags = np.asarray(m.flag).ravel()
            thickness = "" if m.thickness is None else f"{m.thickness.mm:.4g}"
            return ([_fmt(m.rigid_force_n), _fmt(m.total_force_n), _fmt(m.force_ratio), _fmt(m.modulus_kpa),
                     _fmt(m.modulus_lo_kpa), _fmt(m.modulus_hi_kpa),
                     ["" if k == NO_CLASS else names[k] for k in klass.tolist()],
                     [Flag(int(x)).text for x in flags.tolist()], _fmt(m.held_age_s),
                     np.asarray(m.apparent).ravel().astype(int).tolist(), _fmt(m.pressure_contrast),
                     _fmt(m.pressure_contrast_se)], [thickness])
    w = csv.writer(f, lineterminator="\n")
    w.writerow(["t_s", "device_time_s", "row", "col", "contact", *header])
    rows, cols = pipeline.device.rows, pipeline.device.cols
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    n = 0
    duration = max(rec.duration_s, 1e-9)
    for block, t_s in rec.blocks():
        for m in pipeline.process(block):
            per_taxel, per_map = cells(m)
            cols_out = zip(rr.ravel().tolist(), cc.ravel().tolist(),
                           np.asarray(m.contact).ravel().astype(int).tolist(), *per_taxel, strict=True)
            w.writerows([f"{m.t_s:.6f}", f"{m.device_time_s:.6f}", *row, *per_map] for row in cols_out)
            n += rows * cols
        progress(float(t_s[-1]) / duration)
    return n


POSE_COLUMNS = ["t_s", "host_time_s", "name", *(f"m{r}{c}" for r in range(3) for c in range(4)),
                "x_mm", "y_mm", "z_mm", "qx", "qy", "qz", "qw", "jaw_angle_deg", "sender_time_s", "source"]


def _poses(rec, f, progress) -> int:
    """One row per recorded tool pose: its matrix's upper 3x4 row by row (mm), its position and
    quaternion, its jaw angle (empty cells where the pose gives none)."""
    import math

    from devices.poses import quaternion_from_matrix

    def num(x: float) -> str:
        return repr(float(x)) if math.isfinite(x) else ""

    w = csv.writer(f, lineterminator="\n")
    w.writerow(POSE_COLUMNS)
    track = rec.poses
    for r in track.records:
        if r.matrix is None:
            geometry = [""] * 19
        else:
            geometry = [repr(float(v)) for v in r.matrix[:3].ravel()] + \
                [repr(float(v)) for v in r.matrix[:3, 3]] + [repr(v) for v in quaternion_from_matrix(r.matrix)]
        w.writerow([f"{r.time_s:.6f}", repr(r.host_time_s), r.name, *geometry, num(r.jaw_angle_deg),
                    num(r.sender_time_s), r.source])
    progress(1.0)
    return len(track)


def _fmt(a) -> list[str]:
    import numpy as np

    a = np.asarray(a, dtype=np.float64).ravel()
    return ["" if not np.isfinite(x) else f"{x:.6g}" for x in a.tolist()]
