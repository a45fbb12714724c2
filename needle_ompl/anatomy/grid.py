"""Index boxes of a voxel grid and nearest-voxel lookups (grids: a 4x4 affine taking the index
(i, j, k) of a voxel centre to world mm, and a shape)."""

from __future__ import annotations

import math

import numpy as np

Box = tuple[slice, slice, slice]
"""An index box of a grid (three slices)."""


def grid_bounds(affine: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """World box (low, high) holding every voxel of the grid (centres +- half a voxel)."""
    corners = np.array([[i, j, k] for i in (-0.5, shape[0] - 0.5) for j in (-0.5, shape[1] - 0.5)
                        for k in (-0.5, shape[2] - 0.5)])
    world = corners @ np.asarray(affine, float)[:3, :3].T + np.asarray(affine, float)[:3, 3]
    return world.min(axis=0), world.max(axis=0)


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


def voxel_lookup(volume: np.ndarray, affine: np.ndarray, points: np.ndarray, outside: int) -> np.ndarray:
    """``volume`` at the nearest voxel of each world point (m, 3); ``outside`` off the grid."""
    inv = np.linalg.inv(affine)
    idx = np.rint(np.asarray(points, float).reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(volume.shape)), axis=1)
    out = np.full(idx.shape[0], outside, np.int64)
    out[ok] = volume[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
    return out
