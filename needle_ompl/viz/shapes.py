"""What an obstacle looks like, for drawing: a ball or a triangle mesh, in mm.

The viewer and the figures draw any obstacle, not only the types the package ships, by
asking :func:`obstacle_shape` for one of two primitives. It tries, in this order:

1. ``center`` (3,) and ``radius`` attributes -> :class:`Ball`;
2. a ``mesh()`` method returning a triangle mesh (a ``trimesh.Trimesh`` or anything with
   ``vertices`` (V,3) and ``faces`` (F,3)) -> :class:`Mesh`;
3. ``vertices`` and ``faces`` attributes -> :class:`Mesh`;
4. ``to_dict()`` (the scene-file form) holding ``type: sphere`` with ``center`` and
   ``radius``, or inline ``vertices`` and ``faces`` -> :class:`Ball` / :class:`Mesh`;
5. ``world()`` (an obstacle bringing its own collision world) whose world has ``vertices``
   and ``faces`` (a triangle-mesh world) -> :class:`Mesh`.

Anything else (or malformed data) gives None: the obstacle is not drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class Ball:
    """A sphere: centre (3,) and radius, mm."""

    center: np.ndarray
    radius: float

    def extent(self) -> np.ndarray:
        """(2, 3) corners of the bounding box (mm)."""
        return self.center[None, :] + np.array([[-1.0], [1.0]]) * self.radius


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: float vertices (V, 3) in mm and int faces (F, 3) indexing them."""

    vertices: np.ndarray
    faces: np.ndarray

    def extent(self) -> np.ndarray:
        """(2, 3) corners of the bounding box (mm)."""
        return np.vstack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


Shape = Ball | Mesh


def _ball(center: Any, radius: Any) -> Ball | None:
    try:
        c = np.asarray(center, float).reshape(3)
        r = float(radius)
    except (TypeError, ValueError):
        return None
    return Ball(c, r) if np.all(np.isfinite(c)) and np.isfinite(r) and r > 0 else None


def _mesh(vertices: Any, faces: Any) -> Mesh | None:
    try:
        v = np.asarray(vertices, float)
        f = np.asarray(faces, np.int64)
    except (TypeError, ValueError):
        return None
    if (v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.size == 0
            or not np.all(np.isfinite(v)) or f.min() < 0 or f.max() >= len(v)):
        return None
    return Mesh(v, f)


def obstacle_shape(obstacle: Any) -> Shape | None:
    """The drawable primitive of ``obstacle`` (rules in the module docstring), or None."""
    if hasattr(obstacle, "center") and hasattr(obstacle, "radius"):
        return _ball(obstacle.center, obstacle.radius)
    if callable(getattr(obstacle, "mesh", None)):
        mesh = obstacle.mesh()
        return _mesh(getattr(mesh, "vertices", None), getattr(mesh, "faces", None))
    if hasattr(obstacle, "vertices") and hasattr(obstacle, "faces"):
        return _mesh(obstacle.vertices, obstacle.faces)
    if callable(getattr(obstacle, "to_dict", None)):
        d = obstacle.to_dict()
        if not isinstance(d, dict):
            return None
        if d.get("type") == "sphere" and "center" in d and "radius" in d:
            return _ball(d["center"], d["radius"])
        if "vertices" in d and "faces" in d:
            return _mesh(d["vertices"], d["faces"])
    if callable(getattr(obstacle, "world", None)):
        world = obstacle.world()
        if hasattr(world, "vertices") and hasattr(world, "faces"):
            return _mesh(world.vertices, world.faces)
    return None
