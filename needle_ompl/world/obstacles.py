"""Obstacle shapes a scene file can name, each with a signed clearance to world points.

``clearance(points)`` is the signed distance (mm) from each point to the obstacle's surface,
negative inside. New types register a parser with :func:`register_obstacle_type`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..validate import mapping, no_unknown_keys, number, require, vector


class Obstacle(ABC):
    """A solid the needle tube must stay clear of."""

    @abstractmethod
    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m,) from points (m, 3) to the surface; negative inside."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """The scene-file form."""

    def keeps_clear(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(m,) bool: each point lies farther than ``radius`` from the obstacle."""
        return self.clearance(points) > radius

    def bind_reach(self, reach: Any) -> None:  # noqa: B027 (most obstacles need nothing)
        """Learn the box every plan point lies in (:class:`needle_ompl.anatomy.crop.Reach`);
        obstacles known only near the needle (segmentations) crop themselves to it."""


@dataclass(frozen=True, eq=False)
class Sphere(Obstacle):
    """A ball: clearance = |p - center| - radius."""

    center: np.ndarray
    radius: float

    def clearance(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(points, float) - self.center, axis=-1) - self.radius

    def to_dict(self) -> dict[str, Any]:
        return {"type": "sphere", "center": self.center.tolist(), "radius": self.radius}


def _parse_sphere(source: str, field: str, obj: dict[str, Any], base_dir: Path | None) -> Sphere:
    no_unknown_keys(source, obj, {"type", "center", "radius"}, field + ".")
    center = vector(source, field + ".center", require(source, obj, "center", field + "."))
    radius = number(source, field + ".radius", require(source, obj, "radius", field + "."),
                    minimum=0.0, strict=True)
    return Sphere(center, radius)


Parser = Callable[[str, str, dict[str, Any], "Path | None"], Obstacle]
_PARSERS: dict[str, Parser] = {"sphere": _parse_sphere}


def register_obstacle_type(name: str, parser: Parser) -> None:
    """Make ``type: name`` readable in scene files."""
    _PARSERS[name] = parser


def parse_obstacle(source: str, field: str, obj: Any, base_dir: Path | None = None) -> Obstacle:
    """One obstacle entry of a scene file."""
    obj = mapping(source, field, obj)
    kind = require(source, obj, "type", field + ".")
    if kind not in _PARSERS:
        raise InputError(source, field + ".type",
                         f"unknown obstacle type {kind!r} (known: {', '.join(sorted(_PARSERS))})")
    return _PARSERS[kind](source, field, dict(obj), base_dir)
