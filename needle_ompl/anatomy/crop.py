"""Where a needle of a scene can be, as an index box of an image grid.

Every point x of a plan's needle lies on the shaft from its base b to its tip at the target t,
a curve of length <= L = ``max_length``; the base lies within R of the insertion site c (R: the
patch radius, or the insertion tolerance without a patch). A chord is never longer than its
arc, so |x - b| + |x - t| <= L and, with |x - c| <= |x - b| + R,

    |x - c| + |x - t| <= L + R,

an ellipsoid with foci c and t and semi-major axis a = (L + R) / 2 (semi-minor
b = sqrt(a^2 - |t - c|^2 / 4)). :class:`Reach` is that ellipsoid's axis-aligned bounding box
(half-extent sqrt(a^2 u_k^2 + b^2 (1 - u_k^2)) along world axis k, u the unit focal axis),
cut to the scene's bounds and grown by ``margin`` (the tube radius, the checks' safety margin
and a few voxels, so that every obstacle voxel a tube check can touch is inside).
:func:`index_box` turns a world box into the index box of a grid that covers it (any affine:
its eight corners are mapped, then rounded outward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .structures import Box


@dataclass(frozen=True)
class Reach:
    """Target and insertion site (mm), base tolerance R and maximum length L (mm), the scene's
    bounds and the margin (mm)."""

    target: np.ndarray
    insertion: np.ndarray
    base_radius: float
    max_length: float
    bounds_low: np.ndarray
    bounds_high: np.ndarray
    margin: float

    def world_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the reachable ellipsoid's box, within bounds, grown by the margin."""
        t, c = np.asarray(self.target, float), np.asarray(self.insertion, float)
        a = 0.5 * (self.max_length + self.base_radius)
        f = 0.5 * float(np.linalg.norm(t - c))
        b = math.sqrt(max(a * a - f * f, 0.0))
        u = (t - c) / (2.0 * f) if f > 0 else np.zeros(3)
        half = np.sqrt(a * a * u * u + b * b * (1.0 - u * u))
        mid = 0.5 * (t + c)
        low = np.maximum(mid - half, self.bounds_low) - self.margin
        high = np.minimum(mid + half, self.bounds_high) + self.margin
        return low, high

    def key(self) -> list[float]:
        """The numbers the box depends on (for cache keys)."""
        return [round(float(v), 6) for v in (*self.target, *self.insertion, self.base_radius,
                                            self.max_length, *self.bounds_low, *self.bounds_high,
                                            self.margin)]


def index_box(affine: np.ndarray, shape: tuple[int, int, int], low: np.ndarray, high: np.ndarray,
              pad: int = 0) -> Box | None:
    """Index slices of the voxels of a grid whose centres can lie in the world box [low, high]
    (plus ``pad`` voxels each side), clipped to the grid; None when they miss it."""
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                        for z in (low[2], high[2])], float)
    inv = np.linalg.inv(np.asarray(affine, float))
    idx = corners @ inv[:3, :3].T + inv[:3, 3]
    lo = np.floor(idx.min(axis=0)).astype(int) - pad
    hi = np.ceil(idx.max(axis=0)).astype(int) + 1 + pad
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array(shape))
    if np.any(hi <= lo):
        return None
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))  # type: ignore[return-value]


def grow(box: Box, shape: tuple[int, int, int], voxels: np.ndarray) -> Box:
    """``box`` grown by ``voxels`` (per axis) each side, clipped to the grid."""
    return tuple(slice(max(0, s.start - int(math.ceil(v))), min(n, s.stop + int(math.ceil(v))))
                 for s, n, v in zip(box, shape, voxels, strict=True))  # type: ignore[return-value]


def box_affine(affine: np.ndarray, box: Box) -> np.ndarray:
    """The affine of the sub-grid ``box`` (its voxel (0, 0, 0) is the box's first voxel)."""
    out = np.array(affine, float)
    out[:3, 3] = affine[:3, :3] @ np.array([s.start for s in box], float) + affine[:3, 3]
    return out
