"""Label maps (NIfTI, NRRD, DICOM series) on disk, in the project's image world frame.

**World frame.** Every image is converted once, at load time, to the project's image world
frame: **RAS+ millimetres** (+x toward the patient's right, +y anterior, +z superior), the
NIfTI convention. A :class:`LabelMap` holds the label array in
index order (i, j, k) and the 4x4 affine taking the index of a voxel *centre* to RAS mm:

- NIfTI (``.nii``, ``.nii.gz``, nibabel): the header's best affine (sform if its code > 0,
  else qform), already RAS; a file with neither code set has no world frame and is rejected.
- NRRD (``.nrrd``, ``.nhdr``, pynrrd): ``space directions`` (one row per axis),
  ``space origin`` and ``space``; ``left-posterior-superior`` (LPS, DICOM/ITK), ``left-anterior-
  superior`` and ``right-anterior-superior`` are supported and mapped to RAS by
  RAS = diag(-1, -1, 1) LPS (diag(-1, 1, 1) for LAS).
- DICOM series (a folder of slices, pydicom): ImagePositionPatient, ImageOrientationPatient
  and PixelSpacing, LPS mapped to RAS the same way (:mod:`.dicom_series`).

The same anatomy written as NIfTI and as NRRD therefore imports to the same world positions.

"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..jit import numba
from .grid import grid_bounds, voxel_lookup

_NRRD_TO_RAS = {
    "left-posterior-superior": (-1.0, -1.0, 1.0), "lps": (-1.0, -1.0, 1.0),
    "left-anterior-superior": (-1.0, 1.0, 1.0), "las": (-1.0, 1.0, 1.0),
    "right-anterior-superior": (1.0, 1.0, 1.0), "ras": (1.0, 1.0, 1.0),
}


@dataclass(frozen=True, eq=False)
class LabelMap:
    """Integer labels (I, J, K) and the affine taking voxel-centre indices to RAS mm."""

    data: np.ndarray
    affine: np.ndarray
    source: str = "image"

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size (mm) along each index axis."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    def labels_at(self, points: np.ndarray) -> np.ndarray:
        """Label of the nearest voxel of each point; -1 outside the grid."""
        return voxel_lookup(self.data, self.affine, points, -1)

    def present_labels(self) -> list[int]:
        """The label values that occur, ascending (one pass, no copy for 8- and 16-bit maps;
        computed once per map)."""
        return list(self._present)

    @functools.cached_property
    def _present(self) -> tuple[int, ...]:
        if self.data.dtype.itemsize <= 2:
            counts = _label_counts(self.data.ravel(order="K"), 1 << (8 * self.data.dtype.itemsize))
            return tuple(np.flatnonzero(counts).tolist())
        return tuple(np.unique(self.data).tolist())

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World box (low, high) holding every voxel (centres +- half a voxel)."""
        return grid_bounds(self.affine, self.data.shape)


def read_label_map(path: str | Path) -> LabelMap:
    """Read a NIfTI or NRRD label map, or a folder holding a DICOM series, into the RAS world
    frame (cached per file version)."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "", "no such file")
    files = [path, *path.iterdir()] if path.is_dir() else [path]
    stamp = max(f.stat().st_mtime_ns for f in files)
    return _read_cached(str(path.resolve()), stamp)


@functools.lru_cache(maxsize=8)
def _read_cached(path: str, mtime_ns: int) -> LabelMap:  # noqa: ARG001 (cache key)
    name = path.lower()
    if Path(path).is_dir():
        from .dicom_series import read_dicom_series

        data, affine = read_dicom_series(path)
    elif name.endswith((".nii", ".nii.gz")):
        data, affine = read_nifti(path)
    elif name.endswith((".nrrd", ".nhdr")):
        data, affine = read_nrrd(path)
    elif name.endswith(".dcm"):
        raise InputError(path, "", "a DICOM series is read from its folder: name the folder, not a slice")
    else:
        raise InputError(path, "", "unknown image format (expected .nii, .nii.gz, .nrrd, .nhdr "
                         "or a DICOM series folder)")
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(path, "affine", "voxel-to-world transform is singular or not finite")
    data = _integer_labels(path, data)
    data.flags.writeable = False
    return LabelMap(data, affine, path)


def nifti_proxy(path: str, source: str | None = None) -> tuple[Any, np.ndarray]:
    """(nibabel's array proxy, whose voxels are read when it is sliced, RAS affine) of a NIfTI
    file: its best affine, sform if its code > 0 else qform. InputError naming ``source``
    (default: the path) otherwise."""
    import nibabel as nib

    source = path if source is None else source
    try:
        img = nib.load(path)
    except Exception as exc:  # nibabel raises many types for a corrupt file
        raise InputError(source, "", f"cannot read NIfTI: {exc}") from None
    header = img.header
    if int(header["sform_code"]) <= 0 and int(header["qform_code"]) <= 0:
        raise InputError(source, "sform_code", "neither sform nor qform is set: no world frame")
    return img.dataobj, np.asarray(img.affine, float)


def read_nifti(path: str, source: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(voxels as stored, RAS affine) of a NIfTI file (:func:`nifti_proxy`, read whole)."""
    proxy, affine = nifti_proxy(path, source)
    try:
        data = np.asanyarray(proxy)
    except Exception as exc:  # a truncated or corrupt (gzip) stream fails only here
        raise InputError(path if source is None else source, "data",
                         f"cannot read the voxels (truncated or corrupt?): {exc}") from None
    return data, affine


def read_nrrd(path: str, source: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(voxels as stored, RAS affine) of an NRRD file in LPS, LAS or RAS: ``space directions``
    (one row per axis) and ``space origin`` mapped to RAS. InputError naming ``source`` (default:
    the path) otherwise."""
    import nrrd

    source = path if source is None else source
    try:
        data, header = nrrd.read(path)
    except Exception as exc:  # pynrrd raises NRRDError, ValueError, OSError ...
        raise InputError(source, "", f"cannot read NRRD: {exc}") from None
    if "space" not in header:
        raise InputError(source, "space", "missing: the file names no patient frame")
    space = str(header["space"]).lower()
    if space not in _NRRD_TO_RAS:
        raise InputError(source, "space", f"unsupported {header['space']!r} (use LPS, LAS or RAS)")
    try:
        dirs = np.asarray(header["space directions"], float)
    except KeyError:
        raise InputError(source, "space directions", "missing") from None
    except (TypeError, ValueError):
        raise InputError(source, "space directions", "not numbers") from None
    if dirs.shape != (3, 3) or not np.all(np.isfinite(dirs)):
        raise InputError(source, "space directions", "expected a 3-D image (three finite 3-vectors)")
    if abs(np.linalg.det(dirs)) < 1e-12:
        raise InputError(source, "space directions", "not invertible")
    origin = np.asarray(header.get("space origin", np.zeros(3)), float)
    affine = np.eye(4)
    affine[:3, :3] = dirs.T
    affine[:3, 3] = origin
    return data, np.diag([*_NRRD_TO_RAS[space], 1.0]) @ affine


def _integer_labels(path: str, data: np.ndarray) -> np.ndarray:
    data = np.asarray(data)
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise InputError(path, "data", f"expected a 3-D label map, got shape {data.shape}")
    if data.dtype.kind == "f":
        if np.isnan(data).any():
            raise InputError(path, "data", "contains NaN")
        if not np.all(np.isfinite(data)) or np.any(data != np.rint(data)):
            raise InputError(path, "data", "labels must be integers")
    elif data.dtype.kind not in "iub":
        raise InputError(path, "data", f"unsupported voxel type {data.dtype}")
    if data.size and data.min() < 0:
        raise InputError(path, "data", "labels must be >= 0")
    top = int(data.max()) if data.size else 0
    dtype = np.uint8 if top < 1 << 8 else np.uint16 if top < 1 << 16 else np.uint32
    return np.asarray(data, dtype)  # in the file's own memory order: a C-order copy costs seconds


@numba.njit(cache=True)
def _label_counts(flat: np.ndarray, size: int) -> np.ndarray:
    """How often each value 0..size-1 occurs in ``flat``."""
    counts = np.zeros(size, np.int64)
    for v in flat:
        counts[v] += 1
    return counts


def write_nifti(path: str | Path, data: np.ndarray, affine: np.ndarray) -> None:
    """Write a label map (RAS affine) as NIfTI with sform and qform set (code 1)."""
    import nibabel as nib

    img = nib.Nifti1Image(np.asarray(data, np.uint8 if data.max() < 256 else np.int16), affine)
    img.set_sform(affine, code=1)
    img.set_qform(affine, code=1)
    nib.save(img, str(path))


def write_nrrd(path: str | Path, data: np.ndarray, affine: np.ndarray,
               space: str = "left-posterior-superior") -> None:
    """Write a label map given with a RAS affine as NRRD in ``space`` (gzip)."""
    import nrrd

    affine = np.diag([*_NRRD_TO_RAS[space], 1.0]) @ np.asarray(affine, float)
    header = {"space": space, "space directions": affine[:3, :3].T, "space origin": affine[:3, 3],
              "kinds": ["domain"] * 3, "encoding": "gzip"}
    nrrd.write(str(path), np.asarray(data, np.uint8 if data.max() < 256 else np.int16), header)


