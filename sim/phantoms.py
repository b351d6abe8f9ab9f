"""Tissue phantoms: a rectangle of tissue with a background modulus and inclusions.

A phantom file (``resources/tissues/*.toml``) has exactly these keys::

    name = "liver-with-tumour"
    description = "..."          # optional
    thickness_mm = 3.0
    size_mm = [60.0, 30.0]       # x along the jaw, y across it
    modulus_kpa = 6.0            # background
    [[inclusions]]               # optional, any number
    shape = "disc"               # disc | ellipse | vessel
    center_mm = [20.0, 5.0]
    radius_mm = 3.0              # disc
    modulus_kpa = 60.0
    # ellipse: semi_axes_mm = [a, b], angle_deg (optional, default 0)
    # vessel: width_mm, angle_deg (optional, default 0), pulse_hz, pulse_kpa (optional)

Tissue coordinates run from (0, 0) to ``size_mm``; outside that rectangle there
is no tissue (``modulus_at`` gives NaN). Inclusions are painted in file order:
where two overlap, the later one wins. A pulsing vessel's modulus swings between
``modulus_kpa`` (diastole) and ``modulus_kpa + pulse_kpa`` (systole) as
``modulus_kpa + pulse_kpa * (1 + sin(2 pi pulse_hz t)) / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
from devices.tomlfile import read_toml
from resources import resource_path

SHAPES = ("disc", "ellipse", "vessel")
TOP_REQUIRED = ("name", "thickness_mm", "size_mm", "modulus_kpa")
TOP_OPTIONAL = ("description", "inclusions")
INCLUSION_REQUIRED = {
    "disc": ("shape", "center_mm", "modulus_kpa", "radius_mm"),
    "ellipse": ("shape", "center_mm", "modulus_kpa", "semi_axes_mm"),
    "vessel": ("shape", "center_mm", "modulus_kpa", "width_mm"),
}
INCLUSION_OPTIONAL = {
    "disc": (),
    "ellipse": ("angle_deg",),
    "vessel": ("angle_deg", "pulse_hz", "pulse_kpa"),
}
OUTSIDE = -2  # paint index of a point off the tissue
BACKGROUND = -1  # paint index of a point on the background


@dataclass(frozen=True)
class Inclusion:
    """One region of different stiffness inside a phantom."""

    shape: str
    center_mm: tuple[float, float]
    modulus_kpa: float
    radius_mm: float = 0.0
    semi_axes_mm: tuple[float, float] = (0.0, 0.0)
    width_mm: float = 0.0
    angle_deg: float = 0.0
    pulse_hz: float = 0.0
    pulse_kpa: float = 0.0

    @property
    def pulsing(self) -> bool:
        return self.pulse_hz > 0 and self.pulse_kpa > 0

    def contains(self, x_mm, y_mm) -> np.ndarray:
        """Boolean mask of the points (broadcast x, y) inside this inclusion."""
        dx = np.asarray(x_mm, dtype=float) - self.center_mm[0]
        dy = np.asarray(y_mm, dtype=float) - self.center_mm[1]
        if self.shape == "disc":
            return dx * dx + dy * dy <= self.radius_mm**2
        theta = math.radians(self.angle_deg)
        c, s = math.cos(theta), math.sin(theta)
        u = dx * c + dy * s  # along the axis
        v = -dx * s + dy * c  # across it
        if self.shape == "ellipse":
            a, b = self.semi_axes_mm
            return (u / a) ** 2 + (v / b) ** 2 <= 1.0
        return np.abs(v) <= self.width_mm / 2.0

    def modulus_kpa_at(self, t_s) -> np.ndarray:
        """This inclusion's modulus at time(s) ``t_s`` (constant unless it pulses)."""
        t = np.asarray(t_s, dtype=float)
        if not self.pulsing:
            return np.full(t.shape, self.modulus_kpa)
        return self.modulus_kpa + self.pulse_kpa * 0.5 * (1.0 + np.sin(2 * np.pi * self.pulse_hz * t))


@dataclass(frozen=True)
class Phantom:
    """A tissue phantom: rectangle ``size_mm`` of background modulus with inclusions."""

    name: str
    thickness_mm: float
    size_mm: tuple[float, float]
    modulus_kpa: float
    inclusions: tuple[Inclusion, ...] = ()
    description: str = ""
    source: str = field(default="", compare=False)

    @property
    def pulsing(self) -> bool:
        return any(inc.pulsing for inc in self.inclusions)

    def contains(self, x_mm, y_mm) -> np.ndarray:
        """Boolean mask of the points on the tissue rectangle."""
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
        return (x >= 0) & (x <= self.size_mm[0]) & (y >= 0) & (y <= self.size_mm[1])

    def paint(self, x_mm, y_mm) -> np.ndarray:
        """Index of what lies at each point: the topmost inclusion, BACKGROUND or OUTSIDE (int16)."""
        x, y = np.broadcast_arrays(np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float))
        index = np.where(self.contains(x, y), BACKGROUND, OUTSIDE).astype(np.int16)
        on = index == BACKGROUND
        for i, inc in enumerate(self.inclusions):
            index[on & inc.contains(x, y)] = i
        return index

    def modulus_at(self, x_mm, y_mm, t_s=0.0) -> np.ndarray:
        """Young's modulus (kPa) at points (x, y) and times t, broadcast together; NaN off the tissue."""
        x, y, t = np.broadcast_arrays(
            np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float), np.asarray(t_s, dtype=float)
        )
        index = self.paint(x, y)
        out = np.where(index == OUTSIDE, np.nan, self.modulus_kpa)
        for i, inc in enumerate(self.inclusions):
            hit = index == i
            if hit.any():
                out[hit] = inc.modulus_kpa_at(t[hit]) if inc.pulsing else inc.modulus_kpa
        return out


# --- loading and validation -------------------------------------------------------------


def shipped_phantoms() -> list[str]:
    """Names of the phantoms shipped in ``resources/tissues``."""
    return sorted(p.stem for p in resource_path("tissues").glob("*.toml"))


def resolve_phantom_path(name_or_path: str | Path) -> Path:
    """A phantom file: ``name_or_path`` itself if it is a file, else the shipped phantom of that name."""
    text = str(name_or_path)
    path = Path(text).expanduser()
    if path.is_file():
        return path
    looks_like_path = text.endswith(".toml") or "/" in text or "\\" in text
    shipped = resource_path("tissues", f"{text}.toml")
    if not looks_like_path and shipped.is_file():
        return shipped
    if looks_like_path:
        what = ("is a directory, not a phantom file" if path.is_dir()
                else "not a regular file" if path.exists() else "no such file")
        raise FileFormatError(f"tissue file {text}: {what}")
    raise InvalidValueError(
        f"tissue {text!r}: not a file and not a shipped phantom "
        f"(shipped: {', '.join(shipped_phantoms())})"
    )


def load_phantom(name_or_path: str | Path) -> Phantom:
    """Load a shipped phantom by name (``"liver-with-tumour"``) or a phantom file, validated."""
    path = resolve_phantom_path(name_or_path)
    return parse_phantom(read_toml(path), source=str(path))


def parse_phantom(data: dict, source: str = "<phantom>") -> Phantom:
    """Validate a phantom's TOML table; every problem raises one line naming the key."""
    _check_keys(data, TOP_REQUIRED, TOP_OPTIONAL, source, "")
    name = _string(data, "name", source, "")
    description = _string(data, "description", source, "") if "description" in data else ""
    thickness = _number(data, "thickness_mm", source, "", positive=True)
    size = _pair(data, "size_mm", source, "", positive=True)
    modulus = _number(data, "modulus_kpa", source, "", positive=True)
    raw = data.get("inclusions", [])
    if not isinstance(raw, list) or not all(isinstance(item, dict) for item in raw):
        raise FileFormatError(f"{source}: key 'inclusions' must be an array of tables ([[inclusions]])")
    inclusions = tuple(_parse_inclusion(item, source, f"inclusions[{i}].") for i, item in enumerate(raw))
    return Phantom(name, thickness, size, modulus, inclusions, description, source)


def _parse_inclusion(item: dict, source: str, prefix: str) -> Inclusion:
    if "shape" not in item:
        raise FileFormatError(f"{source}: key '{prefix}shape' is missing (one of {', '.join(SHAPES)})")
    shape = item["shape"]
    if shape not in SHAPES:
        raise InvalidValueError(
            f"{source}: key '{prefix}shape' is {shape!r}; it must be one of {', '.join(SHAPES)}"
        )
    _check_keys(item, INCLUSION_REQUIRED[shape], INCLUSION_OPTIONAL[shape], source, prefix,
                what=f"a {shape}")
    kwargs = {
        "shape": shape,
        "center_mm": _pair(item, "center_mm", source, prefix, positive=False),
        "modulus_kpa": _number(item, "modulus_kpa", source, prefix, positive=True),
    }
    if shape == "disc":
        kwargs["radius_mm"] = _number(item, "radius_mm", source, prefix, positive=True)
    elif shape == "ellipse":
        kwargs["semi_axes_mm"] = _pair(item, "semi_axes_mm", source, prefix, positive=True)
    else:
        kwargs["width_mm"] = _number(item, "width_mm", source, prefix, positive=True)
    if "angle_deg" in item:
        kwargs["angle_deg"] = _number(item, "angle_deg", source, prefix, positive=False)
    for key in ("pulse_hz", "pulse_kpa"):
        if key in item:
            kwargs[key] = _number(item, key, source, prefix, positive=False, non_negative=True)
    return Inclusion(**kwargs)


def _check_keys(table: dict, required, optional, source: str, prefix: str, what: str = "a phantom"):
    allowed = set(required) | set(optional)
    for key in table:
        if key not in allowed:
            raise FileFormatError(
                f"{source}: unknown key '{prefix}{key}' ({what} takes {', '.join(sorted(allowed))})"
            )
    for key in required:
        if key not in table:
            raise FileFormatError(f"{source}: key '{prefix}{key}' is missing ({what} needs it)")


def _string(table: dict, key: str, source: str, prefix: str) -> str:
    value = table[key]
    if not isinstance(value, str):
        raise FileFormatError(f"{source}: key '{prefix}{key}' must be a string, got {value!r}")
    return value


def _number(table, key, source, prefix, *, positive: bool, non_negative: bool = False) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FileFormatError(f"{source}: key '{prefix}{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise InvalidValueError(f"{source}: key '{prefix}{key}' must be positive, got {value!r}")
    if non_negative and value < 0:
        raise InvalidValueError(f"{source}: key '{prefix}{key}' must not be negative, got {value!r}")
    _check_magnitude(value, key, source, prefix)
    return float(value)


MAX_MAGNITUDE = 1e6  # mm (1 km), kPa (1 GPa), Hz, degrees: beyond any phantom; keeps the forward model finite


def _check_magnitude(value, key, source, prefix) -> None:
    if abs(value) > MAX_MAGNITUDE:
        raise InvalidValueError(
            f"{source}: key '{prefix}{key}' must be at most {MAX_MAGNITUDE:g} in size, got {value!r}")


def _pair(table, key, source, prefix, *, positive: bool) -> tuple[float, float]:
    value = table[key]
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise FileFormatError(f"{source}: key '{prefix}{key}' must be two finite numbers [a, b], got {value!r}")
    if positive and any(v <= 0 for v in value):
        raise InvalidValueError(f"{source}: key '{prefix}{key}' must be positive, got {value!r}")
    for v in value:
        _check_magnitude(v, key, source, prefix)
    return (float(value[0]), float(value[1]))
