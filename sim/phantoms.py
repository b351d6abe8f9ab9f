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
    depth_mm = 0.0               # optional: from the sensor face to the inclusion's top (0: at the surface)
    height_mm = 2.0              # optional: its height (default: on to the far side of the sheet)
    # ellipse: semi_axes_mm = [a, b], angle_deg (optional, default 0)
    # vessel: width_mm, angle_deg (optional, default 0), pulse_hz, pulse_kpa (optional)
    # sphere: radius_mm (its height is its diameter)

Tissue coordinates run from (0, 0) to ``size_mm``; outside that rectangle there
is no tissue (``modulus_at`` gives NaN). Depth runs from the tissue's surface on
the sensor face (0) to the far surface (``thickness_mm``), on the other jaw. Inclusions are painted in file order:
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
    depth_mm: float = 0.0  # from the sensor face to the inclusion's top
    height_mm: float = math.inf  # its height (a prism; a sphere's own height is its diameter)

    @property
    def bottom_mm(self) -> float:
        """Depth of the inclusion's far side (inf: through the sheet)."""
        return self.depth_mm + self.height_mm

    @property
    def at_surface(self) -> bool:
        return self.depth_mm == 0.0

    @property
    def pulsing(self) -> bool:
        return self.pulse_hz > 0 and self.pulse_kpa > 0

    def _offsets(self, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
        return (np.asarray(x_mm, dtype=float) - self.center_mm[0],
                np.asarray(y_mm, dtype=float) - self.center_mm[1])

    def contains(self, x_mm, y_mm, depth_mm=None) -> np.ndarray:
        """Boolean mask of the points (broadcast x, y, depth) inside this inclusion; without a depth,
        inside its outline (what a mark on the tissue is scored against)."""
        if depth_mm is None:
            return self.shape.contains(*self._offsets(x_mm, y_mm))
        dx, dy = self._offsets(x_mm, y_mm)
        return self.shape.contains_at(dx, dy, np.asarray(depth_mm, dtype=float) - self.depth_mm, self.height_mm)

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
    # a linear thickness gradient (mm of thickness per mm along x, y); thickness_mm is then the
    # thickness at the sheet's centre (docs/simulator.md, "Phantoms")
    thickness_gradient: tuple[float, float] = (0.0, 0.0)

    def thickness_at(self, x_mm, y_mm) -> np.ndarray:
        """The sheet's thickness (mm) at (x, y): ``thickness_mm`` at its centre, changing by its gradient."""
        gx, gy = self.thickness_gradient
        cx, cy = self.size_mm[0] / 2.0, self.size_mm[1] / 2.0
        return (self.thickness_mm + gx * (np.asarray(x_mm, dtype=float) - cx)
                + gy * (np.asarray(y_mm, dtype=float) - cy))

    @property
    def thickest_mm(self) -> float:
        """The sheet's greatest thickness (``thickness_mm`` without a gradient)."""
        gx, gy = self.thickness_gradient
        return self.thickness_mm + abs(gx) * self.size_mm[0] / 2.0 + abs(gy) * self.size_mm[1] / 2.0

    @property
    def thinnest_mm(self) -> float:
        """The sheet's least thickness (at a corner when it has a gradient)."""
        gx, gy = self.thickness_gradient
        return self.thickness_mm - abs(gx) * self.size_mm[0] / 2.0 - abs(gy) * self.size_mm[1] / 2.0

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

    def paint(self, x_mm, y_mm, depth_mm=0.0) -> np.ndarray:
        """Index of what lies at each point (at ``depth_mm`` from the sensor face; 0: the surface on the
        face): the topmost inclusion, BACKGROUND or OUTSIDE (int16)."""
        x, y, z = np.broadcast_arrays(np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float),
                                      np.asarray(depth_mm, dtype=float))
        index = np.where(self.contains(x, y) & (z >= 0) & (z <= self.thickest_mm),
                         BACKGROUND, OUTSIDE).astype(np.int16)
        on = index == BACKGROUND
        for i, inc in enumerate(self.inclusions):
            index[on & inc.contains(x, y, z)] = i
        return index

    @property
    def buried(self) -> tuple[Inclusion, ...]:
        """The inclusions that do not reach the surface on the sensor face."""
        return tuple(inc for inc in self.inclusions if not inc.at_surface)

    def modulus_at(self, x_mm, y_mm, t_s=0.0, depth_mm=0.0) -> np.ndarray:
        """Young's modulus (kPa) at points (x, y, depth from the sensor face) and times t, broadcast
        together; NaN off the tissue. Depth 0 is the surface the pillars press."""
        x, y, t, z = np.broadcast_arrays(
            np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float), np.asarray(t_s, dtype=float),
            np.asarray(depth_mm, dtype=float))
        index = self.paint(x, y, z)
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
    height = {} if _fixed_height(shape) else {"height_mm": _HEIGHT_MM}
    return Table({"shape": Text(), "center_mm": Pair(-MAX_MAGNITUDE, MAX_MAGNITUDE, unit="mm"),
                  "modulus_kpa": _POSITIVE_KPA, "depth_mm": _DEPTH_MM, **height, **shape.fields, **pulse},
                 closed=True, name=f"a {shape.name}")


def _fixed_height(shape: type[InclusionShape]) -> bool:
    """Whether the shape fixes its own height (a sphere), so a phantom may not give ``height_mm``."""
    return shape.own_height_mm is not InclusionShape.own_height_mm


STIFFENING_MODELS = ("", "neo-hookean")
_POSITIVE_KPA = Number(0.0, MAX_MAGNITUDE, lo_open=True, unit="kPa")
_NON_NEGATIVE_HZ = Number(0.0, MAX_MAGNITUDE, unit="Hz", default=0.0)
_NON_NEGATIVE_KPA = Number(0.0, MAX_MAGNITUDE, unit="kPa", default=0.0)
_DEPTH_MM = Number(0.0, MAX_MAGNITUDE, unit="mm", default=0.0)
_HEIGHT_MM = Number(0.0, MAX_MAGNITUDE, lo_open=True, unit="mm", default=None)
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
    "thickness_gradient": Pair(-1.0, 1.0, unit="mm/mm", default=(0.0, 0.0)),
}, closed=True, name="a phantom")


def load_phantom(name_or_path: str | Path) -> Phantom:
    """Load a shipped phantom by name (``"liver-with-tumour"``) or a phantom file, validated."""
    path = resolve_phantom_path(name_or_path)
    return parse_phantom(read_toml(path, TISSUE_FILE.kind), source=str(path))


def _inclusion(t, i: int, doc) -> Inclusion:
    """One ``[[inclusions]]`` table as an Inclusion, its depth and height checked against the sheet."""
    shape = SHAPES[t["shape"]].from_table(t)
    thickness = doc["thickness_mm"]
    depth = t["depth_mm"]
    own = shape.own_height_mm()
    height = own if own is not None else t.get("height_mm")
    where = t
    if depth >= thickness:
        where.out_of_range("depth_mm", f"must be less than the sheet's thickness_mm ({thickness:g} mm)", depth)
    if height is None:
        height = thickness - depth  # on to the far side of the sheet (the only kind there was before depths)
    elif depth + height > thickness * (1 + 1e-9):
        key = "radius_mm" if own is not None else "height_mm"
        where.out_of_range(key, f"puts the inclusion's far side at {depth + height:g} mm, "
                                f"beyond the sheet's thickness_mm ({thickness:g} mm)", t[key])
    return Inclusion(shape, t["center_mm"], t["modulus_kpa"], t.get("pulse_hz", 0.0), t.get("pulse_kpa", 0.0),
                     depth, height)


def parse_phantom(data: dict, source: str = "<phantom>") -> Phantom:
    """Validate a phantom's TOML table; every problem raises one line naming the key."""
    doc = TISSUE_FILE.check(data, source)
    inclusions = tuple(_inclusion(t, i, doc) for i, t in enumerate(doc["inclusions"]))
    phantom = Phantom(doc["name"], doc["thickness_mm"], doc["size_mm"], doc["modulus_kpa"], inclusions,
                      doc["description"], source, stiffening=doc["stiffening"] or None,
                      prony=tuple((b["g"], b["tau_s"]) for b in doc["prony"]),
                      thickness_gradient=tuple(doc["thickness_gradient"]))
    thinnest = phantom.thinnest_mm
    deepest = max((min(inc.bottom_mm, phantom.thickness_mm) for inc in inclusions if math.isfinite(inc.height_mm)
                   and inc.depth_mm + inc.height_mm < phantom.thickness_mm), default=0.0)
    if phantom.thickness_gradient != (0.0, 0.0) and thinnest <= max(deepest, 0.1 * phantom.thickness_mm):
        below = f" and below every buried inclusion's far side ({deepest:g} mm)" if deepest > 0 else ""
        doc.out_of_range("thickness_gradient", f"thins the sheet to {thinnest:.3g} mm at a corner (thickness_mm "
                         f"{phantom.thickness_mm:g} mm at its centre); it must stay above a tenth of that{below}",
                         list(doc["thickness_gradient"]))
    return phantom
