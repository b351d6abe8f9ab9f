"""Data Palpate ships: calibration, device files, tissue phantoms, scenarios, classes."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent


def resource_path(*parts: str) -> Path:
    """Path of a shipped resource, e.g. ``resource_path("calibration", "default.toml")``."""
    return ROOT.joinpath(*parts)
