"""Inclusion shapes: one small class each, in one registry.

A shape knows its own keys in a phantom file's ``[[inclusions]]`` table, which
points lie inside it, and how far a point is from its centre and its edge (for
scoring a trainee's marks). Coordinates are relative to the inclusion's centre
(mm). Laterally a shape is its outline on the face; through the tissue it is a
prism of its own height (``contains_at``) unless it says otherwise (a sphere). A new shape is one class here, decorated with ``@inclusion_shape``; a name
not registered is an error where a phantom file names it, never a fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from devices.toml_schema import Field, Number, Pair, Section

MAX_MAGNITUDE = 1e6  # mm (1 km), kPa (1 GPa), Hz, degrees: beyond any phantom; keeps the forward model finite
POSITIVE_MM = Number(0.0, MAX_MAGNITUDE, lo_open=True, unit="mm")
ANGLE_DEG = Number(-MAX_MAGNITUDE, MAX_MAGNITUDE, unit="deg", default=0.0)

SHAPES: dict[str, type[InclusionShape]] = {}


def inclusion_shape(cls: type[InclusionShape]) -> type[InclusionShape]:
    """Register a shape under ``cls.name``."""
    if cls.name in SHAPES:
        raise ValueError(f"inclusion shape {cls.name!r} is registered twice")
    SHAPES[cls.name] = cls
    return cls


class InclusionShape:
    """Base of the shapes. ``fields``: its keys in a phantom file; ``pulses``: it may take pulse_hz/pulse_kpa."""

    name: ClassVar[str]
    fields: ClassVar[dict[str, Field]]
    pulses: ClassVar[bool] = False

    @classmethod
    def from_table(cls, table: Section) -> InclusionShape:
        """The shape from an ``[[inclusions]]`` table checked against ``fields``."""
        return cls(**{key: table[key] for key in cls.fields})

    def contains(self, dx_mm, dy_mm) -> np.ndarray:
        """Boolean mask of the points (offsets from the centre, broadcast) inside the shape's outline."""
        raise NotImplementedError

    def contains_at(self, dx_mm, dy_mm, below_top_mm, height_mm: float) -> np.ndarray:
        """Points inside the solid: the outline as a prism ``height_mm`` deep from its top (the face side)."""
        return self.contains(dx_mm, dy_mm) & (below_top_mm >= 0.0) & (below_top_mm <= height_mm)

    def own_height_mm(self) -> float | None:
        """The solid's height when the shape fixes it (a sphere's diameter), else None (``height_mm``)."""
        return None

    def centre_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        """Distance from points to the shape's centre (to its axis, for an elongated one)."""
        return np.hypot(dx_mm, dy_mm)

    def edge_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        """Distance from points to the shape (0 inside it)."""
        raise NotImplementedError

    @property
    def extent_mm(self) -> float:
        """Radius of the circle that stands for the shape where only a circle is drawn."""
        raise NotImplementedError


def _along_across(dx, dy, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    theta = math.radians(angle_deg)
    c, s = math.cos(theta), math.sin(theta)
    return dx * c + dy * s, -dx * s + dy * c


@inclusion_shape
@dataclass(frozen=True)
class Disc(InclusionShape):
    name: ClassVar[str] = "disc"
    fields: ClassVar[dict[str, Field]] = {"radius_mm": POSITIVE_MM}
    radius_mm: float

    def contains(self, dx_mm, dy_mm) -> np.ndarray:
        return dx_mm * dx_mm + dy_mm * dy_mm <= self.radius_mm**2

    def edge_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        return np.maximum(self.centre_distance_mm(dx_mm, dy_mm) - self.radius_mm, 0.0)

    @property
    def extent_mm(self) -> float:
        return self.radius_mm


@inclusion_shape
@dataclass(frozen=True)
class Ellipse(InclusionShape):
    name: ClassVar[str] = "ellipse"
    fields: ClassVar[dict[str, Field]] = {
        "semi_axes_mm": Pair(0.0, MAX_MAGNITUDE, lo_open=True, unit="mm"), "angle_deg": ANGLE_DEG}
    semi_axes_mm: tuple[float, float]
    angle_deg: float = 0.0

    def contains(self, dx_mm, dy_mm) -> np.ndarray:
        u, v = _along_across(dx_mm, dy_mm, self.angle_deg)
        a, b = self.semi_axes_mm
        return (u / a) ** 2 + (v / b) ** 2 <= 1.0

    def edge_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        """Nearest of densely sampled boundary points (0.1 degree), 0 inside."""
        a, b = self.semi_axes_mm
        phi = np.linspace(0.0, 2 * np.pi, 3600, endpoint=False)
        theta = math.radians(self.angle_deg)
        bx = a * np.cos(phi) * math.cos(theta) - b * np.sin(phi) * math.sin(theta)
        by = a * np.cos(phi) * math.sin(theta) + b * np.sin(phi) * math.cos(theta)
        d = np.hypot(dx_mm[..., None] - bx, dy_mm[..., None] - by).min(axis=-1)
        return np.where(self.contains(dx_mm, dy_mm), 0.0, d)

    @property
    def extent_mm(self) -> float:
        return max(self.semi_axes_mm)


@inclusion_shape
@dataclass(frozen=True)
class Vessel(InclusionShape):
    """A straight band of ``width_mm`` through the centre at ``angle_deg`` (it may pulse)."""

    name: ClassVar[str] = "vessel"
    fields: ClassVar[dict[str, Field]] = {"width_mm": POSITIVE_MM, "angle_deg": ANGLE_DEG}
    pulses: ClassVar[bool] = True
    width_mm: float
    angle_deg: float = 0.0

    def contains(self, dx_mm, dy_mm) -> np.ndarray:
        return np.abs(self.centre_distance_mm(dx_mm, dy_mm)) <= self.width_mm / 2.0

    def centre_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        return np.abs(_along_across(dx_mm, dy_mm, self.angle_deg)[1])

    def edge_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        return np.maximum(self.centre_distance_mm(dx_mm, dy_mm) - self.width_mm / 2.0, 0.0)

    @property
    def extent_mm(self) -> float:
        return self.width_mm / 2


@inclusion_shape
@dataclass(frozen=True)
class Sphere(InclusionShape):
    """A ball of ``radius_mm``: its outline is the disc it projects, its top ``depth_mm`` above the face."""

    name: ClassVar[str] = "sphere"
    fields: ClassVar[dict[str, Field]] = {"radius_mm": POSITIVE_MM}
    radius_mm: float

    def contains(self, dx_mm, dy_mm) -> np.ndarray:
        return dx_mm * dx_mm + dy_mm * dy_mm <= self.radius_mm**2

    def contains_at(self, dx_mm, dy_mm, below_top_mm, height_mm: float) -> np.ndarray:
        dz = np.asarray(below_top_mm, dtype=float) - self.radius_mm
        return dx_mm * dx_mm + dy_mm * dy_mm + dz * dz <= self.radius_mm**2

    def own_height_mm(self) -> float | None:
        return 2.0 * self.radius_mm

    def edge_distance_mm(self, dx_mm, dy_mm) -> np.ndarray:
        return np.maximum(self.centre_distance_mm(dx_mm, dy_mm) - self.radius_mm, 0.0)

    @property
    def extent_mm(self) -> float:
        return self.radius_mm
