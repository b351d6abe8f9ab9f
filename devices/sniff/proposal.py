"""A proposed ``[wire]`` section: its keys, notes for a person, and the values per frame it implies."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MIN_LINES = 5
MIN_FRAMES = 5


@dataclass
class Proposal:
    """A proposed ``[wire]`` section: its keys, notes for a person, and the values per frame it implies."""

    format: str
    keys: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    values_per_frame: int | None = None
    frame_rate_hz: float | None = None

    def toml(self) -> str:
        """The section as TOML, its notes as comments above it."""
        out = [f"# {n}" for n in self.notes]
        if self.values_per_frame is not None:
            out.append(f"# [device] must describe rows x cols x films = {self.values_per_frame} values per frame"
                       + (f" (e.g. {_shapes(self.values_per_frame)})" if _shapes(self.values_per_frame) else ""))
        if self.frame_rate_hz:
            out.append(f"# and sample_rate_hz = {self.frame_rate_hz:.4g} (the rate frames arrived at)")
        out.append("[wire]")
        out.append(f'format = "{self.format}"')
        for key, value in self.keys.items():
            out.append(f"{key} = {_toml_value(value)}")
        return "\n".join(out) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\t", "\\t") + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _shapes(values: int) -> str:
    """A few rows x cols x films that make ``values`` (up to 64 x 64)."""
    found = []
    for films in (2, 1):
        if values % films:
            continue
        taxels = values // films
        for rows in range(int(np.ceil(np.sqrt(taxels))), 65):  # the squarest, rows along the jaw
            if taxels % rows == 0 and taxels // rows <= 64:
                found.append(f"{rows} x {taxels // rows} x {films}")
                break
    return ", ".join(found)
