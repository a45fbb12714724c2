"""Where a plan may start: an insertion point, or a patch of the body surface (or anywhere on
the skin: :mod:`needle_ompl.regions.skin`, the same interface).

- **Point** (``radius`` 0): the base must lie within ``tolerance`` of ``center``; with a
  ``direction`` and ``max_angle`` the needle's direction there must lie within that cone.
- **Patch** (``radius`` > 0): a disc of that radius around ``center`` in the plane normal to
  ``direction`` (the inward surface normal: the tangent plane of the body surface at the
  centre). The needle may enter anywhere on the disc with an angle to the normal of at most
  ``max_angle``, and the whole needle stays on the body side of the plane (it never leaves the
  body through the skin and re-enters). A backward search ends at the disc point its tip
  tangent line aims at (clamped into the disc), so straight final arcs are tried first; goal
  samples are uniform on the disc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import arc_points


@dataclass(frozen=True, eq=False)
class InsertionRegion:
    """A point (radius 0) or a disc patch; units mm and rad."""

    center: np.ndarray
    tolerance: float = 0.5
    direction: np.ndarray | None = None
    max_angle: float | None = None
    radius: float = 0.0

    @classmethod
    def of(cls, scene) -> InsertionRegion:
        return cls(scene.insertion, scene.insertion_tolerance, scene.insertion_direction,
                   scene.insertion_max_angle, scene.insertion_radius)

    @property
    def is_patch(self) -> bool:
        return self.radius > 0.0

    def aim(self, p: np.ndarray, R: np.ndarray) -> np.ndarray | None:
        """The point to connect to from tip frame (p, R), or None if the needle points away."""
        if not self.is_patch:
            return self.center
        z = R[:, 2]
        along = float(np.dot(z, self.direction))
        if along <= 1e-9:
            return None
        # backward tangent line p - t z meets the plane dot(x - c, n) = 0
        x = p - (float(np.dot(p - self.center, self.direction)) / along) * z
        off = x - self.center
        r = float(np.linalg.norm(off))
        return x if r <= self.radius else self.center + off * (self.radius / r)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A goal sample: the point itself, or uniform on the disc."""
        if not self.is_patch:
            return self.center
        u, v = _plane_axes(self.direction)
        r = self.radius * math.sqrt(rng.random())
        a = 2.0 * math.pi * rng.random()
        return self.center + r * (math.cos(a) * u + math.sin(a) * v)

    def distance(self, p: np.ndarray) -> float:
        """Distance (mm) from p to the point or to the disc."""
        off = np.asarray(p, float) - self.center
        if not self.is_patch:
            return float(np.linalg.norm(off))
        h = float(np.dot(off, self.direction))
        radial = float(np.linalg.norm(off - h * self.direction))
        return math.hypot(h, max(0.0, radial - self.radius))

    def contains(self, p: np.ndarray) -> bool:
        return self.distance(p) <= self.tolerance

    def admits_direction(self, z: np.ndarray) -> bool:
        """The needle direction at the base lies within the cone (always, without one)."""
        if self.direction is None:
            return True
        return float(np.dot(z, self.direction)) >= math.cos(self.max_angle)

    def admits(self, p: np.ndarray, z: np.ndarray) -> bool:  # noqa: ARG002 - one cone for every point
        """The needle direction z at base point p lies within the cone."""
        return self.admits_direction(z)

    def entry(self, p: np.ndarray, z: np.ndarray) -> dict:
        """What a plan records of its entry: the point, the cone's axis (the inward normal of a
        patch; None without one) and the angle to it (rad)."""
        if self.direction is None:
            return {"point": np.asarray(p, float).tolist(), "normal": None, "angle": None}
        c = max(-1.0, min(1.0, float(np.dot(z, self.direction))))
        return {"point": np.asarray(p, float).tolist(), "normal": self.direction.tolist(),
                "angle": math.acos(c)}

    def inside(self, p: np.ndarray) -> bool:
        """p lies on the body side of the patch plane (always for a point)."""
        return not self.is_patch or float(np.dot(np.asarray(p) - self.center, self.direction)) >= -1e-9

    def arc_inside(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float,
                   spacing: float = 0.5) -> bool:
        """Every sample (<= spacing apart) of the arc of signed length stays on the body side."""
        if not self.is_patch:
            return True
        count = max(1, math.ceil(abs(length) / spacing))
        pts, _ = arc_points(p, R, kappa, phi, np.linspace(0.0, length, count + 1))
        return bool(np.all((pts - self.center) @ self.direction >= -1e-6))


def region_of(scene):
    """A scene's insertion region: its skin (:class:`needle_ompl.regions.skin.SkinRegion`), else its
    point or patch."""
    return scene.skin if scene.skin is not None else InsertionRegion.of(scene)


def _plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to n."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)
