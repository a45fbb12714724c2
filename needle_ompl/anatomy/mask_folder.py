"""A folder of one binary NIfTI mask per structure, as TotalSegmentator writes it.

``aorta.nii.gz``, ``lung_upper_lobe_left.nii.gz``, ...: the structure is the file stem, its
voxels the non-zero ones. Every mask must lie on one grid (shape and affine of the first, to
1e-4 mm); only headers are read up front, each mask's voxels when a scene uses it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import Box
from .structures import Segmentation, Structure

SUFFIXES = (".nii.gz", ".nii")


def mask_files(folder: Path) -> list[tuple[str, Path]]:
    """(structure name, file) of every NIfTI file in ``folder``, sorted by name."""
    out = []
    for f in sorted(folder.iterdir()):
        low = f.name.lower()
        suffix = next((s for s in SUFFIXES if low.endswith(s)), None)
        if suffix is not None and f.is_file():
            out.append((f.name[: -len(suffix)], f))
    return out


def read_mask_folder(folder: str | Path) -> Segmentation:
    import nibabel as nib

    folder = Path(folder)
    files = mask_files(folder)
    if not files:
        raise InputError(str(folder), "", "no NIfTI masks (*.nii.gz, *.nii) and no DICOM series "
                         "in this folder")
    grid = None
    images = []
    for _, f in files:
        try:
            img = nib.load(str(f))
        except Exception as exc:  # nibabel raises many types for a corrupt file
            raise InputError(str(f), "", f"cannot read NIfTI: {exc}") from None
        shape = tuple(int(n) for n in img.shape[:3])
        if len(img.shape) not in (3, 4) or (len(img.shape) == 4 and img.shape[3] != 1):
            raise InputError(str(f), "data", f"expected a 3-D mask, got shape {img.shape}")
        affine = np.asarray(img.affine, float)
        if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise InputError(str(f), "affine", "voxel-to-world transform is singular or not finite")
        if grid is None:
            grid = (shape, affine, f)
        elif shape != grid[0] or not np.allclose(affine, grid[1], atol=1e-4):
            raise InputError(str(f), "affine" if shape == grid[0] else "shape",
                             f"not on the grid of {grid[2].name} ({shape} vs {grid[0]}): every mask "
                             "must share one grid")
        images.append(img)
    names = [n for n, _ in files]
    structures = tuple(Structure(n, 1, i) for i, n in enumerate(names))

    def layer(index: int, box: Box | None) -> np.ndarray:
        img = images[index]
        try:
            data = np.asanyarray(img.dataobj) if box is None else np.asanyarray(img.dataobj[box])
        except Exception as exc:  # truncated or corrupt gzip stream
            raise InputError(str(files[index][1]), "data", f"cannot read the voxels: {exc}") from None
        if data.ndim == 4:
            data = data[..., 0]
        if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
            raise InputError(str(files[index][1]), "data", "contains NaN or infinite values")
        return (data > 0).view(np.uint8)

    assert grid is not None
    return Segmentation(str(folder), grid[1], grid[0], structures, layer, "mask folder")
