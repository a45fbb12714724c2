"""Finer field grids for strongly anisotropic images (thick slices).

The distance field puts an obstacle's surface c = min(s_max / 2, 0.9 s_min) from its voxel
centres (:mod:`.distance_field`). On a grid of thick slices (0.7 x 0.7 x 5 mm, 3 x 3 x 10 mm)
that is far inside the voxels' faces along the thick axis, and a structure one or two voxels
across in-plane interpolates to free space within a fraction of a millimetre of its voxel
centres along that axis: a 10-mm rib becomes a sheet under 1 mm thick. So when the spacings
differ by a factor of :data:`ANISOTROPY` or more, every axis a is split into f_a = round(s_a / s_min)
sub-voxels (nearest neighbour: the same voxel boxes, the same anatomy) before the field is
computed, and the field lives on that grid: sub-voxel j of voxel k along axis a has index
k f_a + j and sits at original index k - 1/2 + (j + 1/2) / f_a. The factors shrink (largest
first) while the refined box would exceed :data:`MAX_VOXELS`.
"""

from __future__ import annotations

import numpy as np

ANISOTROPY = 2.0
"""Refine when the largest spacing is at least this many times the smallest."""
MAX_VOXELS = 64_000_000
"""Largest refined box (voxels; 256 MB of float32)."""


def refinement(spacing: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Sub-voxels per voxel along each axis (all 1 for a nearly isotropic grid)."""
    spacing = np.asarray(spacing, float)
    if spacing.max() < ANISOTROPY * spacing.min():
        return np.ones(3, int)
    f = np.maximum(1, np.rint(spacing / spacing.min())).astype(int)
    while np.prod(np.array(shape) * f) > MAX_VOXELS and f.max() > 1:
        f[int(np.argmax(f))] -= 1
    return f


def refine(volume: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """``volume`` with each voxel repeated ``factors[a]`` times along axis a."""
    for axis, f in enumerate(factors):
        if f > 1:
            volume = np.repeat(volume, int(f), axis=axis)
    return volume


def refined_affine(affine: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The voxel-centre affine of the refined grid (module docstring)."""
    f = np.asarray(factors, float)
    step = np.eye(4)
    step[:3, :3] = np.diag(1.0 / f)
    step[:3, 3] = 0.5 / f - 0.5
    return np.asarray(affine, float) @ step
