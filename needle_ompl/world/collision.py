"""CollisionWorld: is the swept needle tube (radius diameter/2 + clearance) free along an arc?

Every world answers ``clearance(points)`` (signed distance to the nearest obstacle surface) and
``arc_free(p, R, kappa, phi, length, radius)``, which samples the arc at most ``spacing`` apart
(0.5 mm by default) and requires clearance > radius + SAFETY_MARGIN at every sample. The margin
covers the chord between samples (a point between two samples lies within spacing/2 of both,
and for spheres of radius >= 2 mm it can be at most ~0.01 mm closer than both).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from ..geometry import arc_points
from ..jit import numba
from .obstacles import Obstacle, Sphere

SAFETY_MARGIN = 0.02
"""mm added to the tube radius in every planner check (sampling between 0.5 mm samples)."""
CHECK_SPACING = 0.5
"""Largest arc-length step (mm) between collision samples."""


class CollisionWorld(ABC):
    """Obstacles as seen by the planner."""

    @abstractmethod
    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m,) from points (m, 3) to the nearest obstacle (inf if none)."""

    def points_free(self, points: np.ndarray, radius: float) -> bool:
        return bool(np.all(self.clearance(points) > radius))

    def arc_free(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float,
                 radius: float, spacing: float = CHECK_SPACING) -> bool:
        """The arc of signed ``length`` from (p, R) keeps clearance > radius + SAFETY_MARGIN."""
        count = max(1, int(math.ceil(abs(length) / spacing)))
        pts, _ = arc_points(p, R, kappa, phi, np.linspace(0.0, length, count + 1))
        return self.points_free(pts, radius + SAFETY_MARGIN)

    def sphere_arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(centers (k, 3), radii (k,)) when every obstacle is a sphere (numba fast path)."""
        return None


class SphereWorld(CollisionWorld):
    """Spheres, vectorised: clearance = min_k |p - c_k| - r_k."""

    def __init__(self, centers: np.ndarray, radii: np.ndarray) -> None:
        self.centers = np.ascontiguousarray(np.asarray(centers, float).reshape(-1, 3))
        self.radii = np.ascontiguousarray(np.asarray(radii, float).reshape(-1))

    def clearance(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, float).reshape(-1, 3)
        if self.radii.size == 0:
            return np.full(points.shape[0], np.inf)
        d = np.linalg.norm(points[:, None, :] - self.centers[None, :, :], axis=2) - self.radii
        return d.min(axis=1)

    def arc_free(self, p, R, kappa, phi, length, radius, spacing=CHECK_SPACING) -> bool:
        return arc_clear_of_spheres(p, R, kappa, phi, length, radius + SAFETY_MARGIN, spacing,
                                    self.centers, self.radii)

    def sphere_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centers, self.radii


class ObstacleWorld(CollisionWorld):
    """Any mix of obstacle types: the minimum of their clearances."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, float).reshape(-1, 3)
        out = np.full(points.shape[0], np.inf)
        for ob in self.obstacles:
            np.minimum(out, ob.clearance(points), out=out)
        return out


class WorldObstacle(Obstacle):
    """An obstacle that brings its own world (a segmentation's distance field or meshes)."""

    @abstractmethod
    def world(self) -> CollisionWorld:
        """The CollisionWorld of this obstacle alone (built once, then reused)."""


class UnionWorld(CollisionWorld):
    """Several worlds: clearance is their minimum; an arc is free if it is free in each."""

    def __init__(self, worlds: Sequence[CollisionWorld]) -> None:
        self.worlds = tuple(worlds)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        return np.min([w.clearance(points) for w in self.worlds], axis=0)

    def arc_free(self, p, R, kappa, phi, length, radius, spacing=CHECK_SPACING) -> bool:
        return all(w.arc_free(p, R, kappa, phi, length, radius, spacing) for w in self.worlds)


def world_for(obstacles: Sequence[Obstacle]) -> CollisionWorld:
    """The fastest world for these obstacles: spheres only -> :class:`SphereWorld`; each
    :class:`WorldObstacle` brings its own world, joined with the others' in a UnionWorld."""
    own = [o.world() for o in obstacles if isinstance(o, WorldObstacle)]
    if own:
        rest = [o for o in obstacles if not isinstance(o, WorldObstacle)]
        worlds = own + ([world_for(rest)] if rest else [])
        return worlds[0] if len(worlds) == 1 else UnionWorld(worlds)
    if all(isinstance(o, Sphere) for o in obstacles):
        return SphereWorld(np.array([o.center for o in obstacles]).reshape(-1, 3),
                           np.array([o.radius for o in obstacles]))
    return ObstacleWorld(obstacles)


@numba.njit(cache=True, inline="always")
def arc_point(p, R, kappa, c, s, u):
    """numba: the world point (x, y, z) at signed arc length u of the arc from (p, R) with
    curvature kappa bending at angle phi (c = cos phi, s = sin phi): the offset
    lat (c R_x + s R_y) + ax R_z, lat = (1 - cos(kappa u)) / kappa, ax = sin(kappa u) / kappa
    (their series kappa u^2 / 2 and u when kappa |u| < 1e-9)."""
    if kappa * abs(u) < 1e-9:
        lat = kappa * u * u / 2.0
        ax = u
    else:
        lat = (1.0 - math.cos(kappa * u)) / kappa
        ax = math.sin(kappa * u) / kappa
    x = p[0] + R[0, 0] * lat * c + R[0, 1] * lat * s + R[0, 2] * ax
    y = p[1] + R[1, 0] * lat * c + R[1, 1] * lat * s + R[1, 2] * ax
    z = p[2] + R[2, 0] * lat * c + R[2, 1] * lat * s + R[2, 2] * ax
    return x, y, z


@numba.njit(cache=True)
def arc_clear_of_spheres(p, R, kappa, phi, length, radius, spacing, centers, radii):
    """numba: every sample of the arc keeps |x - c_k| - r_k > radius for all spheres."""
    count = max(1, int(math.ceil(abs(length) / spacing)))
    c, s = math.cos(phi), math.sin(phi)
    k = centers.shape[0]
    # only spheres that can reach the arc's bounding ball matter
    reach = abs(length) / 2.0 + radius
    mx, my, mz = arc_point(p, R, kappa, c, s, 0.5 * length)
    near = np.empty(k, np.int64)
    m = 0
    for j in range(k):
        dx = mx - centers[j, 0]
        dy = my - centers[j, 1]
        dz = mz - centers[j, 2]
        lim = reach + radii[j]
        if dx * dx + dy * dy + dz * dz < lim * lim:
            near[m] = j
            m += 1
    if m == 0:
        return True
    for i in range(count + 1):
        x, y, z = arc_point(p, R, kappa, c, s, length * i / count)
        for jj in range(m):
            j = near[jj]
            dx = x - centers[j, 0]
            dy = y - centers[j, 1]
            dz = z - centers[j, 2]
            lim = radii[j] + radius
            if dx * dx + dy * dy + dz * dz <= lim * lim:
                return False
    return True
