"""Named anatomical structures on one voxel grid, from any of the segmentations users have.

:func:`read_segmentation` reads, telling them apart by content:

- a label map (NIfTI, NRRD, or a DICOM series folder): one structure per label value present,
  named by a names file when one is given (:mod:`.label_names`), else by its number;
- a 3D Slicer segmentation ``.seg.nrrd`` (:mod:`.seg_nrrd`): its segments, with names, label
  values, colours and layers (overlapping segments live in separate layers);
- a folder of one binary NIfTI mask per structure, as TotalSegmentator writes it
  (:mod:`.mask_folder`): the structure is the file stem (``aorta.nii.gz`` -> ``aorta``).

A :class:`Segmentation` holds the grid (4x4 voxel-centre index -> RAS mm affine, shape) and
its :class:`Structure` list, and loads voxels lazily: a structure's mask is read when asked
for, optionally only inside an index box, so a folder of a hundred CT-sized masks costs only
the masks a scene uses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import Box, grid_bounds


@dataclass(frozen=True)
class Structure:
    """One named structure: voxels equal to ``value`` in label volume ``layer``."""

    name: str
    value: int
    layer: int = 0
    colour: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Structures on one grid; ``layer(i, box)`` returns label volume i (or its box)."""

    source: str
    affine: np.ndarray
    shape: tuple[int, int, int]
    structures: tuple[Structure, ...]
    layer: Callable[[int, Box | None], np.ndarray]
    kind: str = "label map"
    content: str = ""
    """Hash of the files' bytes (set by :func:`.catalogue.open_segmentation`)."""

    def names(self) -> list[str]:
        return [s.name for s in self.structures]

    def find(self, items: Sequence[str | int], source: str, field: str) -> list[Structure]:
        """The structures named (or, by label value, numbered) in ``items``.

        A number matches the structure with that label value (it must be unique across
        layers); a name matches exactly, then ignoring case. Anything else raises an
        InputError naming ``source`` and ``field`` and listing the names the file has.
        """
        out: list[Structure] = []
        for item in items:
            hit = self._match(item)
            if hit is None:
                raise InputError(source, field, f"{item!r} is not a structure of {self.source} "
                                 f"(it has: {', '.join(self.names()) or 'none'})")
            if hit not in out:
                out.append(hit)
        return out

    def _match(self, item: str | int) -> Structure | None:
        text = str(item).strip()
        exact = [s for s in self.structures if s.name == text]
        if exact:
            return exact[0]
        folded = [s for s in self.structures if s.name.lower() == text.lower()]
        if folded:
            return folded[0]
        if text.isdigit():
            by_value = [s for s in self.structures if s.value == int(text)]
            if len(by_value) == 1:
                return by_value[0]
        return None

    def mask(self, structures: Sequence[Structure], box: Box | None = None) -> np.ndarray:
        """Boolean mask (the union of ``structures``), of the whole grid or of ``box``."""
        out: np.ndarray | None = None
        for layer in sorted({s.layer for s in structures}):
            data = self.layer(layer, box)
            values = [s.value for s in structures if s.layer == layer]
            hit = data == values[0] if len(values) == 1 else np.isin(data, values)
            out = hit if out is None else out | hit
        if out is None:
            raise ValueError("no structures given")
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World box (low, high) holding every voxel (centres +- half a voxel)."""
        return grid_bounds(self.affine, self.shape)

    @property
    def spacing(self) -> np.ndarray:
        return np.linalg.norm(self.affine[:3, :3], axis=0)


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
        from .dicom_series import is_dicom_folder

        if not is_dicom_folder(path):
            if label_names is not None:
                raise InputError("--label-names", "", f"{path} is a folder of masks: its file names "
                                 "are the structure names")
            from .mask_folder import read_mask_folder

            return read_mask_folder(path)
    elif path.name.lower().endswith(".seg.nrrd"):
        if label_names is not None:
            raise InputError("--label-names", "", f"{path} names its own segments")
        from .seg_nrrd import read_seg_nrrd

        return read_seg_nrrd(path)
    return label_map_segmentation(path, label_names)


def label_map_segmentation(path: Path, label_names: str | Path | None = None) -> Segmentation:
    """A label map as structures: one per label value present but 0 (background)."""
    from .label_map import read_label_map
    from .label_names import read_label_names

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
