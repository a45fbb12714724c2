"""Whether a ball meets a voxel of given labels: an exact test against the voxels themselves.

A voxel of index c is the parallelepiped {A (c + t) : t in [-1/2, 1/2]^3} of the affine A. The
ball of radius r around a world point x meets it when the distance from x to it is at most r; on
grids with orthogonal axes (every scanner grid) that distance is |L (clamp(u, c - 1/2, c + 1/2)
- u)|, u = A^-1 x the point's index coordinates and L the affine's linear part (the nearest
point of a box, taken axis by axis). Only voxels of the index box of the ball are visited.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import numba


def balls_clear(data: np.ndarray, affine: np.ndarray, values: np.ndarray, points: np.ndarray,
                radius: float) -> np.ndarray:
    """(m,) bool: the ball of ``radius`` (mm) around each world point (m, 3) meets no voxel of
    ``data`` whose value is one of ``values``."""
    A = np.asarray(affine, float)
    inv = np.linalg.inv(A)
    points = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 3))
    reach = radius * np.linalg.norm(inv[:3, :3], axis=1)  # index half-extent of the ball per axis
    out = np.ones(points.shape[0], bool)
    _balls_clear(data, np.ascontiguousarray(A[:3, :3]), np.ascontiguousarray(inv[:3, :3]),
                 np.ascontiguousarray(inv[:3, 3]), np.asarray(values, np.int64), points, float(radius),
                 reach, out)
    return out


@numba.njit(cache=True)
def _balls_clear(data, linear, inv_linear, inv_offset, values, points, radius, reach, out):
    n = data.shape
    r2 = radius * radius
    u = np.empty(3)
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    d = np.empty(3)
    for p in range(points.shape[0]):
        for a in range(3):
            u[a] = (inv_linear[a, 0] * points[p, 0] + inv_linear[a, 1] * points[p, 1]
                    + inv_linear[a, 2] * points[p, 2] + inv_offset[a])
            lo[a] = max(0, int(math.floor(u[a] - reach[a] + 0.5)))
            hi[a] = min(n[a] - 1, int(math.ceil(u[a] + reach[a] - 0.5)))
        hit = False
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                for k in range(lo[2], hi[2] + 1):
                    v = data[i, j, k]
                    member = False
                    for value in values:
                        if v == value:
                            member = True
                    if not member:
                        continue
                    c = (i, j, k)
                    for a in range(3):
                        d[a] = min(max(u[a], c[a] - 0.5), c[a] + 0.5) - u[a]
                    s = 0.0
                    for a in range(3):
                        w = linear[a, 0] * d[0] + linear[a, 1] * d[1] + linear[a, 2] * d[2]
                        s += w * w
                    if s <= r2:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        out[p] = not hit
