"""The body a skin region enters, within the needle's reach: mask, depth field, skin points.

:func:`open_body` builds, from a body mask of :mod:`.body` (coarsened, holes filled in whole
axial slices: of the image's axial slab that can reach the target, :func:`~.body.axial_slab`):

1. the crop of the mask to the voxels that can lie in the world box of the ball of radius
   max_length around the target (plus :data:`CROP_PAD` voxels), no point of a needle of that
   length can lie outside it; the sides the crop cuts stay open in the depth field (the body
   goes on there, :func:`~.body.depth_field`), the image's own borders are closed;
2. its depth field D (:func:`~.body.depth_field`) and the **skin points**: the midpoints of the
   faces between a body voxel and an outside voxel of the crop (so not the faces where the
   image or the crop cuts the body) within max_length of the target, moved by one Newton step
   x - D(x) grad D / |grad D|^2 onto D = 0, with the inward unit normals grad D / |grad D|.

Everything is stored in the field cache (:mod:`.field_cache`) under the content hash of the
body's files, its source (structure or threshold), :data:`~.body.BODY_VOXEL`, the target and
max_length: a plan of the scene memory-maps it instead of reading the image again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .body import BODY_VOXEL, depth_field
from .distance_field import DistanceFieldWorld
from .field_cache import FieldCache
from .grid import box_affine, grid_bounds, index_box

CROP_PAD = 2
"""Voxels added to the crop each side (the smoothed normal looks 2 voxels away)."""
VERSION = 1
"""Part of the cache key: raised when what is stored or how it is computed changes."""
_MEMORY: dict[str, Body] = {}
"""Bodies built in this process, by cache digest (a scene parsed twice, or an unwritable cache)."""


@dataclass(frozen=True, eq=False)
class Body:
    """The body in reach: ``mask`` (I, J, K) bool on the grid of ``affine``, its ``depth`` field,
    the world box ``low``/``high`` (the image's box cut to the reach box), skin ``points``
    (m, 3) and inward unit ``normals`` (m, 3)."""

    mask: np.ndarray
    affine: np.ndarray
    depth: DistanceFieldWorld
    low: np.ndarray
    high: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @property
    def spacing(self) -> float:
        """The mask's largest voxel size (mm)."""
        return float(np.linalg.norm(self.affine[:3, :3], axis=0).max())


def open_body(source_spec: Any, source: str, obstacles: tuple, target: np.ndarray, max_length: float,
              cache_dir: Path | None) -> Body:
    """The :class:`Body` of ``source_spec`` (a :class:`needle_ompl.regions.skin.BodySource`) for a needle
    of ``max_length`` reaching ``target``, from the cache in ``cache_dir`` (default: the folder
    of the body's image) when it holds it; ``obstacles``: the scene's, whose opened
    segmentations it reuses."""
    content, folder = source_spec.content(source, obstacles)
    cache = FieldCache(folder if cache_dir is None else cache_dir)
    key = {"body": content, "source": source_spec.key(), "voxel": BODY_VOXEL, "version": VERSION,
           "target": [round(float(v), 4) for v in target], "max_length": float(max_length)}
    name = cache.entry(key).name
    if name in _MEMORY:
        return _MEMORY[name]
    hit = cache.load(key)
    if hit is not None:
        a, meta = hit
        depth = DistanceFieldWorld(a["sdf"], np.array(meta["depth_affine"]), a["diffs"])
        body = Body(a["mask"].view(bool), np.array(meta["affine"]), depth, np.array(meta["low"]),
                    np.array(meta["high"]), np.asarray(a["points"]), np.asarray(a["normals"]))
    else:
        body = _build(source_spec, source, obstacles, np.asarray(target, float), float(max_length))
        cache.store(key, {"mask": body.mask.view(np.uint8), "sdf": body.depth.sdf,
                          "diffs": body.depth.diffs, "points": body.points, "normals": body.normals},
                    {"affine": body.affine.tolist(), "depth_affine": body.depth.affine.tolist(),
                     "low": body.low.tolist(), "high": body.high.tolist()})
    _MEMORY.clear()
    _MEMORY[name] = body
    return body


def _build(source_spec: Any, source: str, obstacles: tuple, target: np.ndarray, max_length: float) -> Body:
    ball = (target - max_length, target + max_length)
    whole, affine = source_spec.mask(source, obstacles, ball)
    image_low, image_high = grid_bounds(affine, whole.shape)
    low, high = np.maximum(image_low, ball[0]), np.minimum(image_high, ball[1])
    box = index_box(affine, whole.shape, low, high, pad=CROP_PAD)
    if box is None or not whole[box].any():
        from ..errors import InputError

        raise InputError(source, "insertion.body", "no body voxel lies within the needle's max_length "
                         "of the target")
    mask = np.ascontiguousarray(whole[box])
    open_sides = np.array([[s.start > 0, s.stop < n] for s, n in zip(box, whole.shape, strict=True)])
    crop_affine = box_affine(affine, box)
    depth = depth_field(mask, crop_affine, source, open_sides)
    points, normals = skin_points(mask, crop_affine, depth, target, max_length)
    return Body(mask, crop_affine, depth, low, high, points, normals)


def skin_points(body: np.ndarray, affine: np.ndarray, depth: DistanceFieldWorld,
                target: np.ndarray | None = None, reach: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Skin points (m, 3) and inward unit normals (m, 3) of a body mask (module docstring), those
    within ``reach`` (plus two voxels) of ``target`` when given."""
    A = np.asarray(affine, float)
    slack = 2.0 * float(np.linalg.norm(A[:3, :3], axis=0).max())
    out = []
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        faces = body[tuple(lo)] != body[tuple(hi)]
        idx = np.column_stack(np.unravel_index(np.flatnonzero(faces), faces.shape)).astype(float)
        idx[:, a] += 0.5
        out.append(idx @ A[:3, :3].T + A[:3, 3])
    x = np.vstack(out)
    if target is not None and np.isfinite(reach):
        x = x[np.linalg.norm(x - target, axis=1) <= reach + slack]
    v = depth.clearance(x)
    g = depth.gradient(x)
    x = x - (v / np.maximum(np.einsum("ij,ij->i", g, g), 1e-12))[:, None] * g
    norm = np.linalg.norm(g, axis=1)
    ok = (norm > 1e-6) & (np.abs(depth.clearance(x)) <= 0.05)
    return x[ok], g[ok] / norm[ok, None]
