"""``palpate screenshot``: render the window headless after streaming for a while and save a PNG."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from app.choices import (
    CAMERAS,
    COLOUR_MODE_NAMES,
    MODES,
    add_pipeline_files_arguments,
    add_source_argument,
    check_pipeline_files,
    window_source,
)
from app.commands._common import taxel_arg


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(v) and 0 <= v <= 600):
        raise argparse.ArgumentTypeError(f"--after must be 0..600 seconds, got {text!r}")
    return v


def register(sub) -> None:
    p = sub.add_parser(
        "screenshot",
        help="render the window headless after S seconds of streaming and save a PNG",
        description=("Open the window without a screen (Qt offscreen, or the X display if there is "
                     "one, e.g. under xvfb-run), stream the source for --after seconds, and save the "
                     "whole window, 3D view included, as a PNG. For docs and checks."),
    )
    add_source_argument(p)
    add_pipeline_files_arguments(p)
    p.add_argument("--out", type=Path, required=True, metavar="PNG", help="where to write the PNG")
    p.add_argument("--after", type=_seconds, default=2.0, metavar="S", help="seconds of streaming first (default 2)")
    p.add_argument("--mode", choices=MODES, default=None, help="mode to show (default: the source's)")
    p.add_argument("--camera", choices=CAMERAS, default=None, help="camera preset")
    p.add_argument("--colour", choices=COLOUR_MODE_NAMES, default=None, help="colour by softness class, modulus (the surface, by the force ratio) or pressure contrast (what lies below, by the total force)")
    p.add_argument("--select", type=taxel_arg, default=None, metavar="ROW,COL", help="select a taxel first")
    p.add_argument("--json", action="store_true", help="print what was saved as JSON")
    p.set_defaults(handler=run)


def run(args) -> int:
    from devices.outpath import check_output_path

    check_output_path(args.out, "--out", overwrite=True, suffix=".png")
    source = window_source(args.source)
    files = check_pipeline_files(args)
    from app.qtapp import run_screenshot

    result = run_screenshot(source, args.mode, args.out, args.after, args.camera, args.colour, args.select,
                            **files)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"saved {result['out']} ({result['width']}x{result['height']}, {result['platform']}, "
              f"source {result['state']})")
    return 0
