"""Lung vessels from a CT: a threshold inside the lungs, for segmentations that lack them.

:func:`vessel_mask` is the whole method (``hu``: the CT in Hounsfield units, ``lungs``: lung
masks on the same voxel grid)::

    inner   = union over lungs of erode(lung, 6-neighbourhood, one voxel)
    vessels = components(inner & (hu > threshold), 26-connected) with >= min_voxels voxels

- **Threshold** (``DEFAULT_THRESHOLD`` = -400 HU). Aerated lung parenchyma measures about
  -900 to -500 HU; blood and soft tissue about +40 HU. At the coarse resolution this is meant
  for (3 x 3 x 10 mm voxels, as slicerio's ``CTChest4``) a vessel fills only part of a voxel,
  and partial-volume vessel voxels sit in between: a 3-mm vessel fills from a quarter of such a
  voxel (running in-plane, about -670 HU) to three quarters (running along the slices, about
  -190 HU). Mixing linearly between -900 and +40 HU, -400 HU counts a voxel as vessel when blood
  fills more than about half of it ((-400 + 900) / 940 = 0.53), while the parenchyma stays out
  (its 95th percentile in ``CTChest4`` is -575 HU in the right lung, -606 HU in the left).
  Airway walls that fill a voxel come in too, which an obstacle should include anyway. Finer
  scans, with less partial volume, can take a higher threshold.
- **Erosion by one voxel** (the 6-neighbourhood, each lung on its own). The voxels at a lung's
  boundary are partial-volumed with the chest wall, diaphragm and mediastinum and often read
  above the threshold; eroding removes them, so the boundary is not taken as vessel. Each lung
  is eroded separately, so where two lung masks touch their common boundary is eroded too. The
  image border does not count as a lung boundary (a lung cut by the field of view keeps its
  vessels up to the border).
- **Small components dropped** (``DEFAULT_MIN_VOXELS`` = 3, 26-connected). Components of one
  or two voxels (<= 190 mm^3 at 3 x 3 x 10 mm) are noise or small peripheral vessels cut
  across, which a needle passes; what remains are the larger vessels, the obstacles of a lung
  biopsy (the paper segments the "large vasculature").

On ``CTChest4`` 732 lung voxels read above -400 HU; the erosion removes 197 of them, the small
components another 241, leaving 294 voxels in 49 components.

:func:`read_ct` reads a CT (NRRD, NIfTI or a DICOM series folder) into the project's RAS world
frame; :func:`add_vessels` is ``needle-ompl scene vessels``: it writes a ``.seg.nrrd`` with every
segment of the input unchanged and the vessels as one more segment in a layer of its own (the
vessels overlap the lungs).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validate import created_folder, output_folder

DEFAULT_THRESHOLD = -400.0
"""HU; voxels strictly above it are vessel candidates (module docstring)."""
DEFAULT_MIN_VOXELS = 3
"""Components (26-connected) with fewer voxels are dropped (module docstring)."""
VESSEL_NAME = "vessels"
VESSEL_COLOUR = (0.55, 0.0, 0.0)
"""Dark red (Slicer segment colour, RGB in 0..1)."""


def vessel_mask(hu: np.ndarray, lungs: np.ndarray | Sequence[np.ndarray],
                threshold: float = DEFAULT_THRESHOLD, min_voxels: int = DEFAULT_MIN_VOXELS) -> np.ndarray:
    """Boolean vessel mask of the CT ``hu`` (I, J, K) inside ``lungs`` (one boolean mask, or a
    sequence of them, each eroded on its own) on the same grid (module docstring)."""
    from scipy import ndimage

    hu = np.asarray(hu)
    if hu.ndim != 3:
        raise ValueError(f"hu: expected a 3-D volume, got shape {hu.shape}")
    if isinstance(lungs, np.ndarray):
        lungs = [lungs]
    masks = [np.asarray(m, bool) for m in lungs]
    if not masks:
        raise ValueError("lungs: no lung mask given")
    for i, m in enumerate(masks):
        if m.shape != hu.shape:
            raise ValueError(f"lungs[{i}]: shape {m.shape} differs from the CT's {hu.shape}")
    if not np.isfinite(threshold):
        raise ValueError(f"threshold: must be finite, got {threshold}")
    if int(min_voxels) != min_voxels or min_voxels < 1:
        raise ValueError(f"min_voxels: must be an integer >= 1, got {min_voxels}")
    cross = ndimage.generate_binary_structure(3, 1)
    inner = np.zeros(hu.shape, bool)
    for m in masks:
        inner |= ndimage.binary_erosion(m, cross, border_value=1)
    candidates = inner & (hu > threshold)
    if min_voxels == 1:
        return candidates
    labels, count = ndimage.label(candidates, ndimage.generate_binary_structure(3, 3))
    if count == 0:
        return candidates
    sizes = np.bincount(labels.ravel())
    keep = sizes >= min_voxels
    keep[0] = False
    return keep[labels]


def read_ct(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(HU volume (I, J, K) float32, 4x4 voxel-centre index -> RAS mm affine) of a CT in NRRD
    (``.nrrd``, ``.nhdr``), NIfTI (``.nii``, ``.nii.gz``) or a DICOM series folder (rescale slope
    and intercept applied); InputError naming the file otherwise."""
    from .dicom_series import read_dicom_series
    from .label_map import read_nifti, read_nrrd

    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "", "no such file or folder")
    name = path.name.lower()
    if path.is_dir():
        data, affine = read_dicom_series(path)
    elif name.endswith((".nii", ".nii.gz")):
        data, affine = read_nifti(str(path))
    elif name.endswith((".nrrd", ".nhdr")):
        data, affine = read_nrrd(str(path))
    else:
        raise InputError(str(path), "", "unknown image format (expected .nrrd, .nhdr, .nii, .nii.gz or a "
                         "DICOM series folder)")
    data = np.asarray(data)
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise InputError(str(path), "data", f"expected a 3-D CT volume, got shape {data.shape}")
    if data.dtype.kind not in "iuf":
        raise InputError(str(path), "data", f"unsupported voxel type {data.dtype}")
    data = np.asarray(data, np.float32)
    if not np.all(np.isfinite(data)):
        raise InputError(str(path), "data", "contains NaN or infinite values")
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(str(path), "affine", "voxel-to-world transform is singular or not finite")
    return data, np.asarray(affine, float)


@dataclass(frozen=True)
class VesselResult:
    """What :func:`add_vessels` wrote: the file, the voxel and component counts, the layer."""

    path: Path
    voxels: int
    components: int
    layer: int
    label_value: int


def add_vessels(ct: str | Path, segmentation: str | Path, lungs: Sequence[str | int], out: str | Path,
                threshold: float = DEFAULT_THRESHOLD, min_voxels: int = DEFAULT_MIN_VOXELS,
                name: str = VESSEL_NAME, colour: tuple[float, float, float] = VESSEL_COLOUR) -> VesselResult:
    """Derive the vessels of ``ct`` inside the ``lungs`` structures (names or label values) of
    the ``.seg.nrrd`` ``segmentation`` and write ``out`` (a ``.seg.nrrd``): every input segment
    unchanged plus ``name`` in a new layer (label value 1). The CT must lie on the
    segmentation's grid (same shape and affine); ``out`` is written through a temporary file
    and a rename. InputError (naming the file or option and the field) on bad input."""
    import slicerio
    from scipy import ndimage

    from .seg_nrrd import read_raw, segmentation_of

    ct, segmentation, out = Path(ct), Path(segmentation), Path(out)
    if not segmentation.name.lower().endswith(".seg.nrrd"):
        raise InputError("--segmentation", "", f"{segmentation} is not a 3D Slicer .seg.nrrd")
    if not out.name.lower().endswith(".seg.nrrd"):
        raise InputError("--out", "", f"{out} must end in .seg.nrrd")
    output_folder(out.parent, "--out")
    if not np.isfinite(threshold):
        raise InputError("--threshold", "", f"must be a finite HU value, got {threshold}")
    if min_voxels < 1:
        raise InputError("--min-voxels", "", f"must be >= 1, got {min_voxels}")
    raw = read_raw(segmentation)
    seg = segmentation_of(raw, segmentation)
    structures = seg.find(list(lungs), "--lungs", "")
    if any(s.name == name for s in seg.structures):
        raise InputError(str(segmentation), "segments", f"already has a segment named {name!r}")
    hu, affine = read_ct(ct)
    if hu.shape != tuple(seg.shape):
        raise InputError(str(ct), "shape", f"grid {hu.shape} differs from the segmentation's "
                         f"{tuple(seg.shape)} ({segmentation}): resample the CT onto the segmentation's grid")
    if not np.allclose(affine, seg.affine, rtol=0.0, atol=1e-3):
        raise InputError(str(ct), "affine", f"voxel-to-world transform differs from the "
                         f"segmentation's ({segmentation}): resample the CT onto the segmentation's grid")
    mask = vessel_mask(hu, [seg.mask([s]) for s in structures], threshold, min_voxels)
    components = int(ndimage.label(mask, ndimage.generate_binary_structure(3, 3))[1])

    voxels = np.asarray(raw["voxels"])
    layers = voxels[None] if voxels.ndim == 3 else voxels
    new = np.zeros((1, *layers.shape[1:]), layers.dtype)
    new[0][mask] = 1
    raw["voxels"] = np.concatenate([layers, new])
    index = layers.shape[0]
    ids = {s.get("id") for s in raw["segments"]}
    seg_id = next(f"Segment_{n}" for n in range(len(ids) + 1, len(ids) + 10_000) if f"Segment_{n}" not in ids)
    hit = np.nonzero(mask)
    extent = ([int(v) for axis in hit for v in (axis.min(), axis.max())] if mask.any()
              else [0, -1, 0, -1, 0, -1])
    raw["segments"] = [*raw["segments"], {"id": seg_id, "name": name, "color": [float(c) for c in colour],
                                          "colorAutoGenerated": False, "labelValue": 1, "layer": index,
                                          "extent": extent, "nameAutoGenerated": False}]
    tmp = out.with_name(f".{out.name[:-len('.seg.nrrd')]}.tmp.seg.nrrd")
    with created_folder(out.parent, "--out"):
        try:
            slicerio.write_segmentation(str(tmp), raw)
            os.replace(tmp, out)
        finally:
            if tmp.exists():
                tmp.unlink()
    return VesselResult(out, int(mask.sum()), components, index, 1)
