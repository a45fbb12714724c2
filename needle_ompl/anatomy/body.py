"""The body a needle enters through the skin: a voxel mask and its depth field.

Three sources, as a scene's ``insertion: {region: skin, body: ...}`` names them
(:mod:`needle_ompl.skin`):

- ``{image: SEG, structure: NAME}``: one structure of a segmentation, such as
  TotalSegmentator's ``body`` mask;
- ``{image: SEG, structures: all}``: the union of every structure of the segmentation;
- ``{ct: CT, threshold: HU}``: the voxels of a CT above ``threshold`` HU (default
  :data:`BODY_HU`), their largest 26-connected component (the patient, not the table or
  the sheets).

Each mask is coarsened to voxels of about :data:`BODY_VOXEL` where its grid is finer, then has
its holes filled in every axial slice (the slices along the array axis
closest to the world's S axis): the lungs, airways and bowel gas are inside the body in an
axial slice although the trachea connects them to the outside in 3-D. The mask is padded with
one free voxel each side, so that a body touching the image's border still has a closed skin
there, and :func:`depth_field` gives its :class:`DistanceFieldWorld` with clearance = depth
under the skin (> 0 inside the body, 0 on the skin: the voxel faces between body and outside
voxels, per :mod:`.distance_field`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .distance_field import DistanceFieldWorld

BODY_VOXEL = 1.5
"""mm: a body mask on a finer grid is coarsened (majority of each block of voxels) to voxels of
at least this size before its holes are filled and its depth computed: the skin needs no finer
grid (its surface moves by at most half a coarse voxel) and a CT-sized grid of 0.7 mm voxels
would cost seconds and gigabytes."""
BODY_HU = -300.0
"""HU above which a CT voxel is body (fat is about -100 HU, aerated lung -900..-500 HU: the
lungs are filled in as holes)."""


def axial_axis(affine: np.ndarray) -> int:
    """The array axis whose direction lies closest to the world's superior (z) axis."""
    axes = np.asarray(affine, float)[:3, :3]
    return int(np.argmax(np.abs(axes[2]) / np.linalg.norm(axes, axis=0)))


def fill_axial(mask: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """``mask`` with the holes of every axial slice filled: the background components of each
    slice (4-connected in the slice) that do not touch the slice's border, found in one
    labelling of the whole volume with in-slice connectivity only."""
    from scipy import ndimage

    axis = axial_axis(affine)
    structure = np.zeros((3, 3, 3), bool)
    centre = [slice(None)] * 3
    centre[axis] = slice(1, 2)
    structure[tuple(centre)] = ndimage.generate_binary_structure(3, 1)[tuple(centre)]
    mask = np.asarray(mask, bool)
    labels, count = ndimage.label(~mask, structure=structure)
    border = np.zeros(mask.shape, bool)
    for a in range(3):
        if a == axis:
            continue
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, 1), slice(-1, None)
        border[tuple(lo)] = True
        border[tuple(hi)] = True
    hole = np.ones(count + 1, bool)
    hole[0] = False
    hole[labels[border]] = False
    return mask | hole[labels]


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of ``mask`` (empty stays empty)."""
    from scipy import ndimage

    labels, count = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    if count <= 1:
        return labels > 0
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def ct_body(ct: str | Path, threshold: float = BODY_HU) -> tuple[np.ndarray, np.ndarray]:
    """(body mask, affine) of a CT: above ``threshold`` HU, largest component, holes filled."""
    from .vessels import read_ct

    hu, affine = read_ct(ct)
    body, affine = coarsen(hu > threshold, affine)
    body = largest_component(body)
    if not body.any():
        raise InputError(str(ct), "", f"no voxel above {threshold:g} HU: no body found")
    return fill_axial(body, affine), affine


def coarsen(mask: np.ndarray, affine: np.ndarray, voxel: float = BODY_VOXEL) -> tuple[np.ndarray, np.ndarray]:
    """``mask`` on a grid of blocks of f_a = max(1, floor(voxel / spacing_a)) voxels per axis
    (a block is in the mask when most of its voxels are) and that grid's affine (a block's
    centre is the mean of its voxels' centres)."""
    A = np.asarray(affine, float)
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    f = np.maximum(1, np.floor(voxel / spacing + 1e-9)).astype(int)
    if np.all(f == 1):
        return np.asarray(mask, bool), A
    shape = -(-np.array(mask.shape) // f) * f
    padded = np.zeros(tuple(shape), np.uint8)
    padded[: mask.shape[0], : mask.shape[1], : mask.shape[2]] = mask
    blocks = padded.reshape(shape[0] // f[0], f[0], shape[1] // f[1], f[1], shape[2] // f[2], f[2])
    counts = blocks.sum(axis=(1, 3, 5), dtype=np.int32)
    out = np.array(A)
    out[:3, :3] = A[:3, :3] * f
    out[:3, 3] = A[:3, 3] + A[:3, :3] @ ((f - 1) / 2.0)
    return 2 * counts > int(np.prod(f)), out


def depth_field(body: np.ndarray, affine: np.ndarray, source: str) -> DistanceFieldWorld:
    """The depth under the skin (mm, > 0 inside) of a body mask on the grid of ``affine``."""
    if not body.any():
        raise InputError(source, "insertion.body", "the body mask has no voxels")
    padded = np.pad(np.asarray(body, bool), 1)
    grown = np.array(affine, float)
    grown[:3, 3] -= grown[:3, :3] @ np.ones(3)  # index (0, 0, 0) is now the pad voxel
    return DistanceFieldWorld.from_mask(~padded, grown)
