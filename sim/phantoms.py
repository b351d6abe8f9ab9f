"""Tissue phantoms: a rectangle of tissue with a background modulus and inclusions.

A phantom file (``resources/tissues/*.toml``) has exactly these keys::

    name = "liver-with-tumour"
    description = "..."          # optional
    thickness_mm = 3.0
    size_mm = [60.0, 30.0]       # x along the jaw, y across it
    modulus_kpa = 6.0            # background
    [[inclusions]]               # optional, any number
    shape = "disc"               # a shape of sim/shapes.py: disc | ellipse | vessel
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

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from devices.errors import FileFormatError, InvalidValueError
from devices.toml_schema import FileSchema, Number, Pair, Table, TableList, Text, Variant
from devices.tomlfile import read_toml
from resources import resource_path
from sim.shapes import MAX_MAGNITUDE, POSITIVE_MM, SHAPES, InclusionShape

OUTSIDE = -2  # paint index of a point off the tissue
BACKGROUND = -1  # paint index of a point on the background


@dataclass(frozen=True)
class Inclusion:
    """One region of different stiffness inside a phantom: a shape (``sim.shapes``) at a centre."""

    shape: InclusionShape
    center_mm: tuple[float, float]
    modulus_kpa: float
    pulse_hz: float = 0.0
    pulse_kpa: float = 0.0

    @property
    def pulsing(self) -> bool:
        return self.pulse_hz > 0 and self.pulse_kpa > 0

    def _offsets(self, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
        return (np.asarray(x_mm, dtype=float) - self.center_mm[0],
                np.asarray(y_mm, dtype=float) - self.center_mm[1])

    def contains(self, x_mm, y_mm) -> np.ndarray:
        """Boolean mask of the points (broadcast x, y) inside this inclusion."""
        return self.shape.contains(*self._offsets(x_mm, y_mm))

    def centre_distance_mm(self, x_mm, y_mm) -> np.ndarray:
        """Distance from points to the inclusion's centre (to a vessel's axis line)."""
        return self.shape.centre_distance_mm(*self._offsets(x_mm, y_mm))

    def edge_distance_mm(self, x_mm, y_mm) -> np.ndarray:
        """Distance from points to the inclusion (0 inside it)."""
        dx, dy = np.broadcast_arrays(*self._offsets(x_mm, y_mm))
        return self.shape.edge_distance_mm(dx, dy)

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
    # Beyond linear elasticity (docs/simulator.md): None or "neo-hookean", and Prony
    # branches (g_i, tau_i s) of the relaxation modulus E(t) = E (1 + sum g_i exp(-t/tau_i)),
    # E = modulus_kpa the relaxed (long-time) modulus.
    stiffening: str | None = None
    prony: tuple[tuple[float, float], ...] = ()

    @property
    def linear_elastic(self) -> bool:
        """No stiffening and no relaxation: ``modulus_kpa`` is then the truth a reading is judged by."""
        return self.stiffening is None and not self.prony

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


def _inclusion_table(shape: type[InclusionShape]) -> Table:
    pulse = {"pulse_hz": _NON_NEGATIVE_HZ, "pulse_kpa": _NON_NEGATIVE_KPA} if shape.pulses else {}
    return Table({"shape": Text(), "center_mm": Pair(-MAX_MAGNITUDE, MAX_MAGNITUDE, unit="mm"),
                  "modulus_kpa": _POSITIVE_KPA, **shape.fields, **pulse}, closed=True, name=f"a {shape.name}")


STIFFENING_MODELS = ("", "neo-hookean")
_POSITIVE_KPA = Number(0.0, MAX_MAGNITUDE, lo_open=True, unit="kPa")
_NON_NEGATIVE_HZ = Number(0.0, MAX_MAGNITUDE, unit="Hz", default=0.0)
_NON_NEGATIVE_KPA = Number(0.0, MAX_MAGNITUDE, unit="kPa", default=0.0)
TISSUE_FILE = FileSchema("tissue file", {
    "name": Text(),
    "description": Text(default=""),
    "thickness_mm": POSITIVE_MM,
    "size_mm": Pair(0.0, MAX_MAGNITUDE, lo_open=True, unit="mm"),
    "modulus_kpa": _POSITIVE_KPA,
    "inclusions": TableList(Variant("shape", {name: _inclusion_table(shape) for name, shape in SHAPES.items()}),
                            min_count=0, default=()),
    "stiffening": Text(choices=STIFFENING_MODELS, default=""),
    "prony": TableList(Table({"g": Number(0.0, 100.0, lo_open=True),
                              "tau_s": Number(0.0, MAX_MAGNITUDE, lo_open=True, unit="s")},
                             closed=True, name="a Prony branch"), min_count=0, default=()),
}, closed=True, name="a phantom")


def load_phantom(name_or_path: str | Path) -> Phantom:
    """Load a shipped phantom by name (``"liver-with-tumour"``) or a phantom file, validated."""
    path = resolve_phantom_path(name_or_path)
    return parse_phantom(read_toml(path, TISSUE_FILE.kind), source=str(path))


def parse_phantom(data: dict, source: str = "<phantom>") -> Phantom:
    """Validate a phantom's TOML table; every problem raises one line naming the key."""
    doc = TISSUE_FILE.check(data, source)
    inclusions = tuple(
        Inclusion(SHAPES[t["shape"]].from_table(t), t["center_mm"], t["modulus_kpa"],
                  t.get("pulse_hz", 0.0), t.get("pulse_kpa", 0.0))
        for t in doc["inclusions"])
    return Phantom(doc["name"], doc["thickness_mm"], doc["size_mm"], doc["modulus_kpa"], inclusions,
                   doc["description"], source, stiffening=doc["stiffening"] or None,
                   prony=tuple((b["g"], b["tau_s"]) for b in doc["prony"]))
