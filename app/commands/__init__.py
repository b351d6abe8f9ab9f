"""One module per ``palpate`` subcommand; each defines ``register(subparsers)``.

Modules import their heavy dependencies (Qt, VTK, scipy) inside the handler so
that ``palpate --help`` and the headless commands stay fast and Qt-free.
"""
