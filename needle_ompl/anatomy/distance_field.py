"""DistanceFieldWorld: a voxel signed distance field queried by trilinear interpolation.

The field is computed once in index space on the voxel grid of a binary obstacle mask, with
the physical voxel spacing, by the ``edt`` package's multi-label anisotropic transform (both
distances below in one threaded pass, float32; the same values as
``scipy.ndimage.distance_transform_edt(..., sampling=spacing)`` to 1e-5 mm at a tenth of its
time):

    sdf = d_out - c  outside the mask,   sdf = -(d_in - c)  inside,

where d_out is the distance from a voxel centre to the nearest obstacle voxel centre, d_in the
distance to the nearest free voxel centre, and c = min(s_max / 2, 0.9 s_min) (s: voxel
spacings) moves the zero level from the voxel centres to the voxel faces, so the interpolated
zero crossing lies halfway between an obstacle voxel and a free one. The error against the
true surface the voxels sample is below one voxel spacing.

World points (mm) map into continuous index coordinates through the inverse of the 4x4
voxel-to-world affine, and the field is interpolated trilinearly. Outside the grid the value at
the nearest grid point v is extended as sqrt(v^2 + e^2) (e: distance to the grid in mm), a
lower bound of the distance to anything inside the grid when v >= 0. Distances are exact in the
grid's own metric, that is for affines whose axes are orthogonal (every scanner grid); a
sheared affine makes them approximate.

``arc_free`` marches along the arc in numba: the interpolant is Lipschitz with a constant
``lipschitz`` computed from the grid, so from a sample with clearance d > r the next sample can
be (d - r) / lipschitz further without skipping a collision; near obstacles the step falls
back to ``spacing`` (0.5 mm), as in every other world.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..jit import numba
from ..world.collision import CHECK_SPACING, SAFETY_MARGIN, CollisionWorld, arc_point


def signed_distance(mask: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Signed distance (float32, mm, negative inside) of a boolean mask with voxel ``spacing``
    (one value per array axis), per the module docstring. The mask must hold both obstacle and
    free voxels (ValueError otherwise)."""
    mask = np.ascontiguousarray(mask, bool)
    spacing = np.asarray(spacing, float)
    if not mask.any() or mask.all():
        raise ValueError("the mask must hold both obstacle and free voxels")
    import edt

    c = np.float32(min(0.5 * float(spacing.max()), 0.9 * float(spacing.min())))
    # labels 1 (free) and 2 (obstacle): each voxel's distance to the nearest voxel of the other
    d = edt.edt(mask.view(np.uint8) + np.uint8(1), anisotropy=tuple(float(v) for v in spacing),
                black_border=False, parallel=os.cpu_count() or 1)
    np.subtract(d, c, out=d)
    np.negative(d, out=d, where=mask)
    return d


class DistanceFieldWorld(CollisionWorld):
    """Obstacles given as a signed distance grid ``sdf`` (I, J, K) and its voxel-to-world
    ``affine`` (4x4, index (i, j, k) of a voxel centre -> world mm)."""

    def __init__(self, sdf: np.ndarray, affine: np.ndarray, diffs: np.ndarray | None = None) -> None:
        self.sdf = np.ascontiguousarray(sdf, np.float32).view()
        self.sdf.flags.writeable = False  # one compiled signature for built and memory-mapped fields
        self.affine = np.asarray(affine, float)
        inv = np.linalg.inv(self.affine)
        self.inv_linear = np.ascontiguousarray(inv[:3, :3])
        self.inv_offset = np.ascontiguousarray(inv[:3, 3])
        self.linear = np.ascontiguousarray(self.affine[:3, :3])
        self.diffs = max_differences(self.sdf) if diffs is None else np.asarray(diffs, float)
        self.lipschitz = _lipschitz(self.diffs, self.inv_linear)

    @classmethod
    def from_mask(cls, mask: np.ndarray, affine: np.ndarray) -> DistanceFieldWorld:
        """The field of a boolean obstacle mask on the grid of ``affine``."""
        spacing = np.linalg.norm(np.asarray(affine, float)[:3, :3], axis=0)
        return cls(signed_distance(mask, spacing), affine)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        points = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 3))
        return _clearance_batch(points, self.sdf, self.inv_linear, self.inv_offset, self.linear)

    def gradient(self, points: np.ndarray, h: float = 0.25) -> np.ndarray:
        """Central-difference gradient (m, 3) of the interpolated field at world points, step h mm."""
        points = np.asarray(points, float).reshape(-1, 3)
        out = np.empty_like(points)
        for a in range(3):
            e = np.zeros(3)
            e[a] = h
            out[:, a] = (self.clearance(points + e) - self.clearance(points - e)) / (2.0 * h)
        return out

    def ray_exit(self, p: np.ndarray, d: np.ndarray, limit: float) -> float:
        """The distance t <= ``limit`` along the unit ray p + t d at which the field first
        falls to 0 from a positive value at p (within 1e-4 mm), or -1 if it does not: marched
        in steps of max(value / lipschitz, 0.05 mm), then bisected."""
        return _ray_exit(np.asarray(p, float), np.asarray(d, float), float(limit), self.lipschitz,
                         self.sdf, self.inv_linear, self.inv_offset, self.linear)

    def arc_free(self, p, R, kappa, phi, length, radius, spacing=CHECK_SPACING) -> bool:
        return _arc_free(np.asarray(p, float), np.asarray(R, float), float(kappa), float(phi),
                         float(length), float(radius) + SAFETY_MARGIN, float(spacing), self.lipschitz,
                         self.sdf, self.inv_linear, self.inv_offset, self.linear)


def max_differences(sdf: np.ndarray) -> np.ndarray:
    """The largest finite difference D_a of ``sdf`` along each index axis a (3,)."""
    return _max_differences(np.ascontiguousarray(sdf, np.float32))


@numba.njit(cache=True)
def _max_differences(sdf: np.ndarray) -> np.ndarray:
    n0, n1, n2 = sdf.shape
    out = np.zeros(3)
    for i in range(n0):
        for j in range(n1):
            for k in range(n2):
                v = sdf[i, j, k]
                if i + 1 < n0:
                    out[0] = max(out[0], abs(sdf[i + 1, j, k] - v))
                if j + 1 < n1:
                    out[1] = max(out[1], abs(sdf[i, j + 1, k] - v))
                if k + 1 < n2:
                    out[2] = max(out[2], abs(sdf[i, j, k + 1] - v))
    return out


def _lipschitz(D: np.ndarray, inv_linear: np.ndarray) -> float:
    """A Lipschitz constant (world mm per mm) of the trilinear interpolant of a grid whose
    largest finite differences along the index axes are ``D``.

    Its index-space partial derivatives are bounded by D_a, so
    |grad_x f| = |inv_linear^T g| <= sqrt(3) ||inv_linear^T diag(D)||_2.
    """
    bound = math.sqrt(3.0) * float(np.linalg.norm(inv_linear.T @ np.diag(D), 2))
    return max(bound, 1.0)


@numba.njit(cache=True, inline="always")
def _value(sdf, inv_linear, inv_offset, linear, x, y, z):
    """Trilinear interpolation at world (x, y, z), extended outside the grid (docstring)."""
    ni, nj, nk = sdf.shape
    u = np.empty(3)
    for a in range(3):
        u[a] = inv_linear[a, 0] * x + inv_linear[a, 1] * y + inv_linear[a, 2] * z + inv_offset[a]
    n = (ni, nj, nk)
    e0 = 0.0
    e1 = 0.0
    e2 = 0.0
    outside = False
    for a in range(3):
        hi = n[a] - 1.0
        if u[a] < 0.0:
            d = u[a]
            u[a] = 0.0
            outside = True
        elif u[a] > hi:
            d = u[a] - hi
            u[a] = hi
            outside = True
        else:
            d = 0.0
        e0 += linear[0, a] * d
        e1 += linear[1, a] * d
        e2 += linear[2, a] * d
    i0 = min(int(u[0]), ni - 2) if ni > 1 else 0
    j0 = min(int(u[1]), nj - 2) if nj > 1 else 0
    k0 = min(int(u[2]), nk - 2) if nk > 1 else 0
    i1 = min(i0 + 1, ni - 1)
    j1 = min(j0 + 1, nj - 1)
    k1 = min(k0 + 1, nk - 1)
    fx = u[0] - i0
    fy = u[1] - j0
    fz = u[2] - k0
    c00 = sdf[i0, j0, k0] * (1.0 - fx) + sdf[i1, j0, k0] * fx
    c10 = sdf[i0, j1, k0] * (1.0 - fx) + sdf[i1, j1, k0] * fx
    c01 = sdf[i0, j0, k1] * (1.0 - fx) + sdf[i1, j0, k1] * fx
    c11 = sdf[i0, j1, k1] * (1.0 - fx) + sdf[i1, j1, k1] * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    v = c0 * (1.0 - fz) + c1 * fz
    if outside:
        e = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        v = math.sqrt(v * v + e * e) if v >= 0.0 else v + e
    return v


@numba.njit(cache=True)
def _clearance_batch(points, sdf, inv_linear, inv_offset, linear):
    out = np.empty(points.shape[0])
    for m in range(points.shape[0]):
        out[m] = _value(sdf, inv_linear, inv_offset, linear, points[m, 0], points[m, 1], points[m, 2])
    return out


@numba.njit(cache=True)
def _ray_exit(p, d, limit, lipschitz, sdf, inv_linear, inv_offset, linear):
    """:meth:`DistanceFieldWorld.ray_exit`."""
    t = 0.0
    v = _value(sdf, inv_linear, inv_offset, linear, p[0], p[1], p[2])
    if not v > 0.0:
        return -1.0
    while True:
        step = max(v / lipschitz, 0.05)
        t_next = min(limit, t + step)
        v = _value(sdf, inv_linear, inv_offset, linear, p[0] + t_next * d[0], p[1] + t_next * d[1],
                   p[2] + t_next * d[2])
        if v <= 0.0:
            lo, hi = t, t_next
            while hi - lo > 1e-4:
                mid = 0.5 * (lo + hi)
                if _value(sdf, inv_linear, inv_offset, linear, p[0] + mid * d[0], p[1] + mid * d[1],
                          p[2] + mid * d[2]) > 0.0:
                    lo = mid
                else:
                    hi = mid
            return hi
        if t_next >= limit:
            return -1.0
        t = t_next


@numba.njit(cache=True)
def _arc_free(p, R, kappa, phi, length, radius, spacing, lipschitz, sdf, inv_linear, inv_offset,
              linear):
    """Every point of the arc keeps sdf > radius: samples <= spacing apart, or further where
    the Lipschitz bound proves the gap free (module docstring)."""
    c, s = math.cos(phi), math.sin(phi)
    total = abs(length)
    sign = 1.0 if length >= 0.0 else -1.0
    t = 0.0
    while True:
        x, y, z = arc_point(p, R, kappa, c, s, sign * t)
        d = _value(sdf, inv_linear, inv_offset, linear, x, y, z)
        if not d > radius:
            return False
        if t >= total:
            return True
        t = min(total, t + max(spacing, (d - radius) / lipschitz))
