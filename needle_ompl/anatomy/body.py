"""The body a needle enters through the skin: a voxel mask and its depth field.

Three sources, as a scene's ``insertion: {region: skin, body: ...}`` names them
(:mod:`needle_ompl.regions.skin`):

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
from ..jit import numba
from .distance_field import DistanceFieldWorld
from .grid import box_affine, index_box

BODY_VOXEL = 1.5
"""mm: a body mask on a finer grid is coarsened (majority of each block of voxels) to voxels of
at least this size before its holes are filled and its depth computed: the skin needs no finer
grid (its surface moves by at most half a coarse voxel) and a CT-sized grid of 0.7 mm voxels
would cost seconds and gigabytes."""
SLAB_PAD = 8
"""Image slices kept beyond the reach on each side of an axial slab (:func:`axial_slab`)."""
BODY_HU = -300.0
"""HU above which a CT voxel is body (fat is about -100 HU, aerated lung -900..-500 HU: the
lungs are filled in as holes)."""


def axial_axis(affine: np.ndarray) -> int:
    """The array axis whose direction lies closest to the world's superior (z) axis."""
    axes = np.asarray(affine, float)[:3, :3]
    return int(np.argmax(np.abs(axes[2]) / np.linalg.norm(axes, axis=0)))


def fill_axial(mask: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """``mask`` with the holes of every axial slice filled: the background pixels of each slice
    that no 4-connected path of background pixels joins to the slice's border."""
    axis = axial_axis(affine)
    slices = np.ascontiguousarray(np.moveaxis(np.asarray(mask, bool), axis, 0)).view(np.uint8)
    return np.moveaxis(_fill_slices(slices).view(bool), 0, axis)


@numba.njit(cache=True)
def _fill_slices(mask: np.ndarray) -> np.ndarray:
    """Hole filling per slice mask[s] (uint8): a flood fill of the background from the
    slice's border; what it does not reach is set."""
    S, H, W = mask.shape
    out = mask.copy()
    reached = np.zeros((H, W), np.uint8)
    si = np.empty(H * W, np.int32)
    sj = np.empty(H * W, np.int32)
    for s in range(S):
        reached[:] = 0
        top = 0
        for i in range(H):  # the border: whole first and last rows, the ends of the others
            for j in range(0, W, 1 if i == 0 or i == H - 1 else max(1, W - 1)):
                if mask[s, i, j] == 0 and reached[i, j] == 0:
                    reached[i, j] = 1
                    si[top], sj[top] = i, j
                    top += 1
        while top > 0:
            top -= 1
            i, j = si[top], sj[top]
            if i + 1 < H and reached[i + 1, j] == 0 and mask[s, i + 1, j] == 0:
                reached[i + 1, j] = 1
                si[top], sj[top] = i + 1, j
                top += 1
            if i > 0 and reached[i - 1, j] == 0 and mask[s, i - 1, j] == 0:
                reached[i - 1, j] = 1
                si[top], sj[top] = i - 1, j
                top += 1
            if j + 1 < W and reached[i, j + 1] == 0 and mask[s, i, j + 1] == 0:
                reached[i, j + 1] = 1
                si[top], sj[top] = i, j + 1
                top += 1
            if j > 0 and reached[i, j - 1] == 0 and mask[s, i, j - 1] == 0:
                reached[i, j - 1] = 1
                si[top], sj[top] = i, j - 1
                top += 1
        for i in range(H):
            for j in range(W):
                if mask[s, i, j] == 0 and reached[i, j] == 0:
                    out[s, i, j] = 1
    return out


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of ``mask`` (empty stays empty)."""
    from scipy import ndimage

    labels, count = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    if count <= 1:
        return labels > 0
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def ct_body(ct: str | Path, threshold: float = BODY_HU,
            reach: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(body mask, affine) of a CT, or of its axial slices that can lie in the world box
    ``reach`` (:func:`axial_slab`): above ``threshold`` HU, largest component, holes filled."""
    from .vessels import read_ct

    hu, affine = read_ct(ct)
    if reach is not None:
        slab = axial_slab(hu.shape, affine, *reach)
        hu, affine = hu[slab], box_affine(affine, slab)
    body, affine = coarsen(*c_order(hu > threshold, affine))
    body = largest_component(body)
    if not body.any():
        raise InputError(str(ct), "", f"no voxel above {threshold:g} HU: no body found")
    return fill_axial(body, affine), affine


def c_order(volume: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same voxels in C order without a copy: a Fortran-ordered volume (NIfTI, NRRD) as its
    transpose, with the affine's axes reversed to match (every later step then runs through
    memory in order)."""
    volume = np.asarray(volume)
    if volume.flags.f_contiguous and not volume.flags.c_contiguous:
        A = np.asarray(affine, float)
        return volume.T, A[:, [2, 1, 0, 3]]
    return volume, np.asarray(affine, float)


def axial_slab(shape: tuple[int, ...], affine: np.ndarray, low: np.ndarray, high: np.ndarray
               ) -> tuple[slice, slice, slice]:
    """The index box of the whole grid cut, along its axial axis only, to the slices whose voxels
    can lie in the world box [low, high] (plus :data:`SLAB_PAD` slices each side; the whole grid
    when none can)."""
    box = index_box(affine, shape, low, high, pad=SLAB_PAD)
    out = [slice(0, n) for n in shape]
    if box is not None:
        axis = axial_axis(affine)
        out[axis] = box[axis]
    return tuple(out)  # type: ignore[return-value]


def coarsen(mask: np.ndarray, affine: np.ndarray, voxel: float = BODY_VOXEL) -> tuple[np.ndarray, np.ndarray]:
    """``mask`` (any array: nonzero is in) on a grid of blocks of f_a = max(1, floor(voxel /
    spacing_a)) voxels per axis (a block is in when more than half of its f_0 f_1 f_2 voxels
    are; the blocks of the last, partial row count the missing voxels as out) and that grid's
    affine (a block's centre is the mean of its full block's voxel centres). The counts are
    sums of strided slices, axis by axis (vectorised, in any memory layout)."""
    A = np.asarray(affine, float)
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    f = np.maximum(1, np.floor(voxel / spacing + 1e-9)).astype(int)
    counts = np.asarray(mask) != 0
    if np.all(f == 1):
        return counts, A
    counts = counts.view(np.uint8) if np.prod(f) < 256 else counts.astype(np.uint16)
    for a in range(3):
        if f[a] == 1:
            continue
        short = -counts.shape[a] % f[a]
        if short:
            widths = [(0, 0)] * 3
            widths[a] = (0, int(short))
            counts = np.pad(counts, widths)
        parts = [counts[tuple(slice(i, None, f[a]) if b == a else slice(None) for b in range(3))]
                 for i in range(f[a])]
        counts = parts[0] + parts[1]
        for part in parts[2:]:
            counts += part
    out = np.array(A)
    out[:3, :3] = A[:3, :3] * f
    out[:3, 3] = A[:3, 3] + A[:3, :3] @ ((f - 1) / 2.0)
    return counts > int(np.prod(f)) // 2, out  # 2 c > f_0 f_1 f_2


def depth_field(body: np.ndarray, affine: np.ndarray, source: str,
                open_sides: np.ndarray | None = None) -> DistanceFieldWorld:
    """The depth under the skin (mm, > 0 inside) of a body mask on the grid of ``affine``,
    padded with one voxel each side: outside the body, or where ``open_sides[a, side]`` (a crop
    of a larger mask: the body goes on beyond the array) a copy of the mask's last slice."""
    if not body.any():
        raise InputError(source, "insertion.body", "the body mask has no voxels")
    padded = np.pad(np.asarray(body, bool), 1)
    if open_sides is not None:
        for a in range(3):
            for side, (pad, edge) in enumerate(((0, 1), (-1, -2))):
                if open_sides[a][side]:
                    dst = [slice(None)] * 3
                    src = [slice(None)] * 3
                    dst[a], src[a] = pad, edge
                    padded[tuple(dst)] = padded[tuple(src)]
    grown = np.array(affine, float)
    grown[:3, 3] -= grown[:3, :3] @ np.ones(3)  # index (0, 0, 0) is now the pad voxel
    return DistanceFieldWorld.from_mask(~padded, grown)
