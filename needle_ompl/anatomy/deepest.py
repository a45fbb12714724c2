"""The point deepest inside a structure: a target placed as far from its surface as it can be.

The structure's mask is cut to its bounding box, padded with one free voxel on every side (so a
structure touching the image border is not deeper than what the image shows), and the
anisotropic Euclidean distance transform (``edt``) gives each voxel centre its distance to the
nearest free voxel centre; the voxel with the largest distance (the first in index order among
equals) is the deepest point, mapped to world mm through the grid's affine.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from .structures import Segmentation, Structure


def deepest_point(seg: Segmentation, structure: Structure, source: str) -> tuple[np.ndarray, float]:
    """(world point (3,) mm, its inside distance mm) of ``structure`` (InputError if empty)."""
    hit = deepest_in(seg.mask([structure]), seg.affine)
    if hit is None:
        raise InputError(source, "", f"structure {structure.name!r} of {seg.source} has no voxels")
    return hit


def deepest_in(mask: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(world point (3,) mm, inside distance mm) of the voxel of a boolean ``mask`` on the grid
    of ``affine`` deepest inside it (module docstring); None for an empty mask."""
    import edt

    hit = np.argwhere(mask)
    if hit.size == 0:
        return None
    lo, hi = hit.min(axis=0), hit.max(axis=0) + 1
    box = np.pad(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], 1).astype(np.uint8)
    spacing = np.linalg.norm(np.asarray(affine, float)[:3, :3], axis=0)
    d = edt.edt(box, anisotropy=tuple(float(v) for v in spacing), black_border=False,
                parallel=os.cpu_count() or 1)
    k = np.unravel_index(int(np.argmax(d)), d.shape)
    idx = np.array(k, float) + lo - 1.0
    return idx @ affine[:3, :3].T + affine[:3, 3], float(d[k])
