"""MeshWorld: closed triangle surfaces in a python-fcl BVH, checked against the needle tube.

``clearance(points)``: the unsigned fcl distance from each point to the surface, negative
where ``inside(points)`` says the point lies in the solid (fcl only knows the surface, so the
sign comes from the caller; for a segmentation that is the label mask, whose boundary lies
within half a voxel of the mesh, so a sign error can only occur where |clearance| is below
half a voxel, far under any tube radius).

``arc_free`` covers the swept tube exactly and conservatively: the arc is cut into n equal
pieces of arc length h <= ``PIECE`` (2.5 mm) and each piece's chord carries an fcl capsule of
radius radius + SAFETY_MARGIN + sagitta, sagitta = (1 - cos(kappa h / 2)) / kappa being the
largest distance of the piece from its chord. The tube is free when no capsule touches the
surface and no chord end lies inside the solid (a capsule that does not touch the surface
lies wholly inside or wholly outside it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..geometry import arc_points
from ..world.collision import CHECK_SPACING, SAFETY_MARGIN, CollisionWorld

PIECE = 2.5
"""Largest arc length (mm) of one capsule of the swept tube."""


class MeshWorld(CollisionWorld):
    """Surface ``vertices`` (n, 3, world mm) and ``faces`` (m, 3) in an fcl BVH; ``inside``
    maps points (k, 3) to a boolean array (k,) (True inside the solid)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray,
                 inside: Callable[[np.ndarray], np.ndarray]) -> None:
        import fcl

        self._fcl = fcl
        self.vertices = np.ascontiguousarray(vertices, float)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.inside = inside
        bvh = fcl.BVHModel()
        bvh.beginModel(len(self.vertices), len(self.faces))
        bvh.addSubModel(self.vertices, self.faces)
        bvh.endModel()
        self._mesh = fcl.CollisionObject(bvh, fcl.Transform())
        self._probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform())
        self._dreq = fcl.DistanceRequest()
        self._creq = fcl.CollisionRequest()

    def clearance(self, points: np.ndarray) -> np.ndarray:
        fcl = self._fcl
        points = np.asarray(points, float).reshape(-1, 3)
        out = np.empty(points.shape[0])
        for m, q in enumerate(points):
            self._probe.setTranslation(q)
            out[m] = max(fcl.distance(self._probe, self._mesh, self._dreq, fcl.DistanceResult()), 0.0)
        return np.where(self.inside(points), -out, out)

    def arc_free(self, p, R, kappa, phi, length, radius, spacing=CHECK_SPACING) -> bool:
        fcl = self._fcl
        if length == 0.0:
            return self.points_free(np.asarray(p, float)[None, :], radius + SAFETY_MARGIN)
        n = max(1, int(math.ceil(abs(length) / PIECE)))
        h = abs(length) / n
        sagitta = (1.0 - math.cos(kappa * h / 2.0)) / kappa if kappa * h > 1e-9 else kappa * h * h / 8.0
        ends, _ = arc_points(p, R, kappa, phi, np.linspace(0.0, length, n + 1))
        if np.any(self.inside(ends)):
            return False
        chord = np.diff(ends, axis=0)
        chord_len = np.linalg.norm(chord, axis=1)
        capsule = fcl.CollisionObject(
            fcl.Capsule(radius + SAFETY_MARGIN + sagitta, float(chord_len[0])), fcl.Transform())
        for a, v, ell in zip(ends[:-1], chord, chord_len, strict=True):
            capsule.setTransform(fcl.Transform(_z_to(v / ell), a + 0.5 * v))
            if fcl.collide(capsule, self._mesh, self._creq, fcl.CollisionResult()):
                return False
        return True


def _z_to(d: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis to the unit vector d."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, d)
    c = float(d[2])
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
