"""The body a needle enters through the skin: a voxel mask and its depth field.

Three sources, as a scene's ``insertion: {region: skin, body: ...}`` names them
(:mod:`needle_ompl.skin`):

- ``{image: SEG, structure: NAME}``: one structure of a segmentation, such as
  TotalSegmentator's ``body`` mask;
- ``{image: SEG, structures: all}``: the union of every structure of the segmentation;
- ``{ct: CT, threshold: HU}``: the voxels of a CT above ``threshold`` HU (default
  :data:`BODY_HU`), their largest 26-connected component (the patient, not the table or
  the sheets).

Each mask then has its holes filled in every axial slice (the slices along the array axis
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

BODY_HU = -300.0
"""HU above which a CT voxel is body (fat is about -100 HU, aerated lung -900..-500 HU: the
lungs are filled in as holes)."""


def axial_axis(affine: np.ndarray) -> int:
    """The array axis whose direction lies closest to the world's superior (z) axis."""
    axes = np.asarray(affine, float)[:3, :3]
    return int(np.argmax(np.abs(axes[2]) / np.linalg.norm(axes, axis=0)))


def fill_axial(mask: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """``mask`` with the holes of every axial slice filled."""
    from scipy import ndimage

    axis = axial_axis(affine)
    out = np.moveaxis(np.array(mask, bool), axis, 0)
    for k in range(out.shape[0]):
        out[k] = ndimage.binary_fill_holes(out[k])
    return np.moveaxis(out, 0, axis)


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
    body = largest_component(hu > threshold)
    if not body.any():
        raise InputError(str(ct), "", f"no voxel above {threshold:g} HU: no body found")
    return fill_axial(body, affine), affine


def depth_field(body: np.ndarray, affine: np.ndarray, source: str) -> DistanceFieldWorld:
    """The depth under the skin (mm, > 0 inside) of a body mask on the grid of ``affine``."""
    if not body.any():
        raise InputError(source, "insertion.body", "the body mask has no voxels")
    padded = np.pad(np.asarray(body, bool), 1)
    grown = np.array(affine, float)
    grown[:3, 3] -= grown[:3, :3] @ np.ones(3)  # index (0, 0, 0) is now the pad voxel
    return DistanceFieldWorld.from_mask(~padded, grown)
