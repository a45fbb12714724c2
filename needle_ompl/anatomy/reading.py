"""Any segmentation users have, read into a :class:`~.structures.Segmentation` (RAS world frame).

:func:`read_segmentation` tells the inputs apart by content:

- a label map (NIfTI, NRRD, or a DICOM series folder): one structure per label value present,
  named by a names file when one is given (:mod:`.label_names`), else by its number;
- a 3D Slicer segmentation ``.seg.nrrd`` (:mod:`.seg_nrrd`): its segments, with names, label
  values, colours and layers (overlapping segments live in separate layers);
- a folder of one binary NIfTI mask per structure, as TotalSegmentator writes it
  (:mod:`.mask_folder`): the structure is the file stem (``aorta.nii.gz`` -> ``aorta``).

Each reader depends on :mod:`.structures` only; this module alone knows all of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .dicom_series import is_dicom_folder
from .grid import Box
from .label_map import read_label_map
from .label_names import read_label_names
from .mask_folder import read_mask_folder
from .seg_nrrd import read_seg_nrrd
from .structures import Segmentation, Structure


def source_files(path: str | Path) -> list[Path]:
    """The files whose bytes make up the segmentation at ``path`` (a folder: its files)."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "", "no such file or folder")
    if path.is_dir():
        return sorted(f for f in path.iterdir() if f.is_file())
    return [path]


def read_segmentation(path: str | Path, label_names: str | Path | None = None) -> Segmentation:
    """Any of the four inputs of the module docstring, in the RAS world frame."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "", "no such file or folder")
    if path.is_dir():
        if not is_dicom_folder(path):
            if label_names is not None:
                raise InputError("--label-names", "", f"{path} is a folder of masks: its file names "
                                 "are the structure names")
            return read_mask_folder(path)
    elif path.name.lower().endswith(".seg.nrrd"):
        if label_names is not None:
            raise InputError("--label-names", "", f"{path} names its own segments")
        return read_seg_nrrd(path)
    return label_map_segmentation(path, label_names)


def label_map_segmentation(path: Path, label_names: str | Path | None = None) -> Segmentation:
    """A label map as structures: one per label value present but 0 (background)."""
    names = read_label_names(label_names) if label_names is not None else {}
    lm = read_label_map(path)
    present = lm.present_labels()
    unknown = sorted(set(names) - set(present) - {0})
    if unknown and label_names is not None:
        raise InputError(str(label_names), str(unknown[0]), f"label {unknown[0]} is not in {path} "
                         f"(present: {present})")
    if present == [0]:
        raise InputError(str(path), "data", "every voxel is 0: the label map has no structures")
    structures = tuple(Structure(names[v].name if v in names else str(v), v, 0,
                                 names[v].colour if v in names else None)
                       for v in present if v != 0)

    def layer(index: int, box: Box | None) -> np.ndarray:
        return lm.data if box is None else lm.data[box]

    return Segmentation(str(path), lm.affine, tuple(lm.data.shape), structures, layer, "label map")
