"""The installed Palpate's version: ``palpate --version`` prints it and every log records it."""

from __future__ import annotations


def software_version() -> str:
    """The version of the installed ``palpate`` distribution (``0+unknown`` in a bare checkout)."""
    try:
        from importlib.metadata import version

        return version("palpate")
    except Exception:  # noqa: BLE001 - not installed: a source checkout
        return "0+unknown"
