"""Signed distances to each structure of a segmentation obstacle, near a path.

The obstacle's distance field (:mod:`.distance_field`) is the minimum over all its structures;
this module gives each structure its own, with the field's definition of the surface:

    d(p) = |p - v| - c     outside the structure,    d(p) = -(|p - w| - c)   inside,

where v is the structure's voxel centre nearest to p, w the nearest centre of a voxel not in
the structure, and c = min(s_max / 2, 0.9 s_min) (s: the voxel spacings), so the zero level lies
where the field puts it. On a thick-slice grid the voxels are the field's sub-voxels
(:mod:`.refine`: the same voxel boxes, split along the thick axis) and s their spacings. p is
inside when its own voxel (the one whose box holds it) is a structure voxel.

**How.** On a grid with orthogonal axes a voxel's box is the set of points nearer to its centre
than to any other. So the structure's voxel nearest to an outside point has a face neighbour
outside the structure (the *inner shell*), the outside voxel nearest to an inside point has a
face neighbour in it (the *outer shell*), and a point is inside exactly when its nearest
inner-shell voxel is nearer than its nearest outer-shell voxel (from the nearest voxel of the
wrong kind, the face neighbour towards the point is nearer and of the other shell). Only the
two shells are kept (:func:`shells`): once per scene on the obstacle's reach box (:mod:`.crop`)
grown by :data:`RANGE` mm (from the label volumes, then stored in the field cache next to the
scene, :mod:`.field_cache`), and per path those within ``RANGE`` of the box of its centreline
samples, in a ``scipy.spatial.cKDTree`` each. A distance up to ``RANGE`` is exact for every
point of the path (every voxel that near lies in both boxes); beyond it the trees answer
``inf`` and the distance is ``inf`` (outside) or ``-inf`` (inside).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .grid import Box, grow, index_box
from .obstacle import SegmentationObstacle

if TYPE_CHECKING:
    from scipy.spatial import cKDTree
from .refine import refined_affine, refinement
from .structures import Segmentation, Structure

RANGE = 30.0
"""mm: a structure distance up to this is exact; beyond it (farther outside: ``inf``, deeper
inside: ``-inf``) it is unknown."""
SLACK = 1.0
"""mm added to the path's box, for points between its samples."""


@dataclass(frozen=True, eq=False)
class StructureDistance:
    """The signed distance of the module docstring to one structure, near the points it was
    made for. ``inner`` holds the structure's shell voxel centres, ``outer`` those of the
    voxels just outside it (None: no such voxel near), ``offset`` is c (mm)."""

    structure: Structure
    inner: cKDTree
    outer: cKDTree | None
    offset: float

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m,) of world points (m, 3), mm; ``inf`` beyond :data:`RANGE`."""
        points = np.asarray(points, float).reshape(-1, 3)
        bound = RANGE + self.offset + SLACK
        d_in = self.inner.query(points, distance_upper_bound=bound)[0]
        d_out = (np.full(len(points), np.inf) if self.outer is None
                 else self.outer.query(points, distance_upper_bound=bound)[0])
        return np.where(d_in < d_out, -(d_out - self.offset), d_in - self.offset)


def structure_distances(ob: SegmentationObstacle, points: np.ndarray
                        ) -> list[tuple[Structure, StructureDistance | None]]:
    """Each obstacle structure of ``ob`` with its distance near ``points`` (m, 3) (world mm,
    say a path's centreline samples), or None when no voxel of it lies within :data:`RANGE`
    of their box. (scipy.spatial is imported here, not with the module: a plan in a world of
    spheres needs none of it.)"""
    from scipy.spatial import cKDTree

    seg = ob.segmentation
    points = np.asarray(points, float).reshape(-1, 3)
    shell = shell_voxels(ob)
    f = refinement(seg.spacing, (1, 1, 1))
    fine = seg.spacing / f
    offset = min(0.5 * float(fine.max()), 0.9 * float(fine.min()))
    grow_by = RANGE + offset + SLACK
    box = index_box(seg.affine, seg.shape, points.min(axis=0) - grow_by, points.max(axis=0) + grow_by)
    affine = refined_affine(seg.affine, f)
    out: list[tuple[Structure, StructureDistance | None]] = []
    for i, s in enumerate(ob.structures):
        inner = _in_box(shell[f"inner_{i}"], box)
        if box is None or not len(inner):
            out.append((s, None))
            continue
        outer = _in_box(shell[f"outer_{i}"], box)
        out.append((s, StructureDistance(
            s, cKDTree(_centres(inner, f, affine)),
            cKDTree(_centres(outer, f, affine)) if len(outer) else None, offset)))
    return out


def shell_voxels(ob: SegmentationObstacle) -> dict[str, np.ndarray]:
    """``inner_i`` and ``outer_i`` (int32 (n, 3) grid indices): the shells (:func:`shells`) of
    obstacle structure i on the reach box grown by :data:`RANGE`, from the field cache when
    stored."""
    seg = ob.segmentation
    box = grow(ob.box(), seg.shape, (RANGE + SLACK + float(seg.spacing.max())) / seg.spacing + 1)
    key = {"shells": seg.content, "structures": [[s.name, s.value, s.layer] for s in ob.structures],
           "shape": list(seg.shape), "affine": [round(float(v), 6) for v in np.asarray(seg.affine).ravel()],
           "box": [[s.start, s.stop] for s in box], "range": RANGE}
    hit = ob.cache.load(key)
    if hit is not None:
        return hit[0]
    arrays = _build(seg, ob.structures, box)
    ob.cache.store(key, arrays, {"image": str(ob.path)})
    return arrays


def shells(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(inner, outer) of a boolean volume: its voxels with a face neighbour outside it or off
    the volume, and the voxels outside it with a face neighbour in it."""
    interior = mask.copy()
    grown = mask.copy()
    for a in range(3):
        lo = tuple(slice(None, -1) if b == a else slice(None) for b in range(3))
        hi = tuple(slice(1, None) if b == a else slice(None) for b in range(3))
        interior[lo] &= mask[hi]
        interior[hi] &= mask[lo]
        grown[lo] |= mask[hi]
        grown[hi] |= mask[lo]
        for end in (0, -1):
            interior[tuple(end if b == a else slice(None) for b in range(3))] = False
    return mask & ~interior, grown & ~mask


def _build(seg: Segmentation, structures: Sequence[Structure], box: Box) -> dict[str, np.ndarray]:
    start = np.array([s.start for s in box])
    out: dict[str, np.ndarray] = {}
    for layer in sorted({s.layer for s in structures}):
        part = np.asarray(seg.layer(layer, box))
        for i, s in enumerate(structures):
            if s.layer != layer:
                continue
            mask = part == s.value
            sub = _extent(mask)
            if sub is None:
                out[f"inner_{i}"] = out[f"outer_{i}"] = np.zeros((0, 3), np.int32)
                continue
            inner, outer = shells(mask[sub])
            first = start + [t.start for t in sub]
            out[f"inner_{i}"] = (np.argwhere(inner) + first).astype(np.int32)
            out[f"outer_{i}"] = (np.argwhere(outer) + first).astype(np.int32)
        del part
    return out


def _extent(mask: np.ndarray) -> Box | None:
    """The mask's bounding box grown by one voxel (for the outer shell), or None if empty."""
    out = []
    for a in range(3):
        hit = np.flatnonzero(mask.any(axis=tuple(b for b in range(3) if b != a)))
        if not hit.size:
            return None
        out.append(slice(max(int(hit[0]) - 1, 0), min(int(hit[-1]) + 2, mask.shape[a])))
    return tuple(out)  # type: ignore[return-value]


def _in_box(voxels: np.ndarray, box: Box | None) -> np.ndarray:
    if box is None or not len(voxels):
        return np.zeros((0, 3), np.int64)
    v = np.asarray(voxels)
    lo = np.array([s.start for s in box])
    hi = np.array([s.stop for s in box])
    return v[np.all((v >= lo) & (v < hi), axis=1)]


def _centres(voxels: np.ndarray, f: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """World centres (mm) of the voxels' sub-voxels (all f0 f1 f2 of each) on the grid of
    ``affine`` (the refined grid)."""
    sub = np.array(list(itertools.product(*(range(int(n)) for n in f))), np.int64)
    idx = (np.asarray(voxels, np.int64)[:, None, :] * f + sub[None, :, :]).reshape(-1, 3)
    return idx @ affine[:3, :3].T + affine[:3, 3]
