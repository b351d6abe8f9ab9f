"""``palpate gui``: the window, on a simulated tissue, a serial port or a log."""

from __future__ import annotations

from app.choices import (
    MODES,
    add_pipeline_files_arguments,
    add_source_argument,
    check_pipeline_files,
    window_source,
)


def register(sub) -> None:
    p = sub.add_parser(
        "gui",
        help="open the Palpate window (Training, Monitor, Review)",
        description=("Open the window. With no --source it opens Training mode on the default "
                     "simulated tissue. A source is sim:NAME (a tissue or scenario), serial:PATH "
                     "(a port or an emulator's --link path), log:FILE (a recording) or lsl:NAME (a PVDF "
                     "stream on Lab Streaming Layer, docs/lsl.md)."),
    )
    add_source_argument(p)
    add_pipeline_files_arguments(p)
    p.add_argument("--mode", choices=MODES, default=None, help="mode to open in (default: the source's)")
    p.add_argument("--no-audio", action="store_true", help="do not open an audio output")
    p.set_defaults(handler=run)


def run(args) -> int:
    source = window_source(args.source)
    files = check_pipeline_files(args)
    from app.qtapp import run_gui

    return run_gui(source, args.mode, not args.no_audio, **files)
