"""The ``palpate`` command line.

Every subcommand lives in its own module under ``app.commands`` and registers
itself with ``register(subparsers)``. Errors a user can cause (bad values, bad
files, bad ports) print one line naming the thing and exit 2; interrupting with
Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from devices.errors import PalpateError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM, as a shell reports SIGINT
COMMAND_MODULES = [
    "app.commands.model",
    "app.commands.design",
    "app.commands.gui",
    "app.commands.screenshot",
    "app.commands.calibrate",
    "app.commands.classify",
    "app.commands.devices",
    "app.commands.probe",
    "app.commands.emulate",
    "app.commands.simulate",
    "app.commands.record",
    "app.commands.stream",
    "app.commands.igtl",
    "app.commands.info",
    "app.commands.analyze",
    "app.commands.export",
    "app.commands.import",
    "app.commands.repair",
    "app.commands.library",
    "app.commands.train",
    "app.commands.study",
]


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line and exits 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _VersionAction(argparse.Action):
    """``--version``: looked up only when asked (importlib.metadata is slow to import)."""

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ARG002 - argparse API
        from devices.version import software_version

        print(f"palpate {software_version()}")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="palpate",
        description=(
            "Palpate: tactile feedback from a piezoelectric force-ratio sensor array. "
            "With no command, opens the window in Training mode on simulated tissue. "
            "Research software, not a medical device."
        ),
    )
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="print the version and exit (every log records the version that wrote it)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def default_command() -> list[str]:
    """What ``palpate`` with no arguments runs."""
    return ["gui"]


def main(argv: list[str] | None = None) -> int:
    from app.allocator import limit_arenas

    limit_arenas()  # before any thread: one recorder thread per recording, for hours (app/allocator.py)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv or default_command())
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.handler(args) or 0)
    except BrokenPipeError:
        # the reader went away (``palpate analyze LOG | head``): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"palpate {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (PalpateError, OSError, ValueError) as exc:
        if os.environ.get("PALPATE_DEBUG"):
            raise
        print(f"palpate {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
