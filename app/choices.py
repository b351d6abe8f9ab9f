"""Names the window and the command line share, Qt- and numpy-free (argparse reads them at start-up).

A ``--source`` spec is checked here by the source-kind registry (``app.sources``),
so ``gui`` and ``screenshot`` refuse a bad one before loading Qt.

``COLOUR_MODE_NAMES`` are the names of ``app.colour_modes.COLOUR_MODES``, kept here
so that ``--colour`` needs no numpy; a test keeps the two equal.
"""

from __future__ import annotations

from pathlib import Path

from app.sources import parse_source_spec, source_help

MODES = ("training", "monitor", "review")
CAMERAS = ("top", "side", "iso")
COLOUR_MODE_NAMES = ("class", "modulus", "contrast")

# where the emulator's calm default grasps it: healthy liver, the 16 mm jaw's end 15 mm clear of the
# tumour (at x = 20 mm, r 2.5): the phantom's middle would put the jaw's end on the tumour's edge
DEFAULT_TISSUE_POSITION_MM = (45.0, 15.0)
DEFAULT_SCENARIO = "liver-tumour"
def add_source_argument(parser) -> None:
    """The window commands' ``--source``."""
    parser.add_argument("--source", metavar="SPEC", default=None,
                        help=source_help(f"sim:{DEFAULT_SCENARIO}, a training scenario"))


def add_pipeline_files_arguments(parser) -> None:
    """The window commands' ``--device-file`` and ``--calibration`` (a log uses the files it embeds)."""
    parser.add_argument("--device-file", type=Path, default=None, metavar="FILE",
                        help="device file of the array (default: the shipped 16x8 one; another "
                             "shape needs its own; a log uses the one it embeds); a serial board is read as "
                             "its [wire] section says, an LSL stream without desc/palpate as it describes")
    parser.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                        help="calibration file (default: the shipped one; a log uses the one it embeds)")


def check_pipeline_files(args) -> dict:
    """``--device-file`` and ``--calibration`` read and checked now (one line naming the file), as Backend kwargs."""
    from feedback.calibration import load_calibration
    from feedback.device_config import load_device_config

    if args.device_file is not None:
        load_device_config(args.device_file)
    if args.calibration is not None:
        load_calibration(args.calibration)
    return {"device_file": args.device_file, "calibration": args.calibration}


def window_source(spec: str | None) -> str:
    """A checked ``--source`` spec, or the default training scenario's."""
    if spec is None:
        return f"sim:{DEFAULT_SCENARIO}"
    parse_source_spec(spec)
    return spec
