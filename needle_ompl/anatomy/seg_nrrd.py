"""3D Slicer segmentations (``.seg.nrrd``) through ``slicerio``.

A ``.seg.nrrd`` holds one or more label volumes ("layers"; segments that overlap are kept in
separate layers) on one grid in LPS, and per segment its name, label value, layer and colour.
Every layer is honoured: a structure is (layer, label value). The grid is converted to RAS
(RAS = diag(-1, -1, 1) LPS) like every other image of the project.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import Box
from .structures import Segmentation, Structure

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def read_seg_nrrd(path: str | Path) -> Segmentation:
    """The segments of a ``.seg.nrrd`` as structures (InputError naming the file otherwise)."""
    return segmentation_of(read_raw(path), path)


def read_raw(path: str | Path) -> dict:
    """slicerio's own form of a ``.seg.nrrd`` (InputError naming the file if unreadable)."""
    import slicerio

    try:
        return slicerio.read_segmentation(str(path))
    except Exception as exc:  # slicerio and pynrrd raise many types for a corrupt file
        raise InputError(str(path), "", f"cannot read the Slicer segmentation: {exc}") from None


def segmentation_of(seg: dict, path: str | Path) -> Segmentation:
    """The checked structures and grid of slicerio's form ``seg`` of the file ``path``."""
    path = Path(path)
    segments = seg.get("segments") or []
    if not segments:
        raise InputError(str(path), "segments", "the segmentation has no segments")
    voxels = np.asarray(seg["voxels"])
    layers = voxels[None] if voxels.ndim == 3 else voxels
    if layers.ndim != 4:
        raise InputError(str(path), "voxels", f"expected a 3-D grid (or layers of one), got shape "
                         f"{voxels.shape}")
    ijk_to_lps = np.asarray(seg.get("ijkToLPS"), float)
    if ijk_to_lps.shape != (4, 4) or not np.all(np.isfinite(ijk_to_lps)) \
            or abs(np.linalg.det(ijk_to_lps[:3, :3])) < 1e-12:
        raise InputError(str(path), "space directions", "voxel-to-world transform is singular or not finite")
    structures = []
    for i, s in enumerate(segments):
        name = str(s.get("name") or s.get("id") or f"segment {i}")
        layer = int(s.get("layer", 0))
        if not 0 <= layer < layers.shape[0]:
            raise InputError(str(path), f"Segment{i}_Layer", f"layer {layer} does not exist")
        colour = s.get("color")
        structures.append(Structure(name, int(s["labelValue"]), layer,
                                    None if colour is None else tuple(float(c) for c in colour[:3])))

    def layer_of(index: int, box: Box | None) -> np.ndarray:
        return layers[index] if box is None else layers[index][box]

    return Segmentation(str(path), LPS_TO_RAS @ ijk_to_lps, tuple(layers.shape[1:]), tuple(structures),
                        layer_of, "Slicer segmentation")


def write_seg_nrrd(path: str | Path, layers: np.ndarray, affine_ras: np.ndarray,
                   segments: list[tuple[str, int, int, tuple[float, float, float]]]) -> None:
    """Write label volumes (L, I, J, K) on a RAS grid as a ``.seg.nrrd``; ``segments`` are
    (name, label value, layer, colour) (used to make test data the way Slicer stores it)."""
    import slicerio

    layers = np.asarray(layers, np.uint8)
    seg = slicerio.create_segmentation(layers.shape[1:], LPS_TO_RAS @ np.asarray(affine_ras, float))
    seg["voxels"] = layers[0] if layers.shape[0] == 1 else layers
    seg["segments"] = [{"id": f"Segment_{i + 1}", "name": name, "labelValue": value, "layer": layer,
                        "color": list(colour)} for i, (name, value, layer, colour) in enumerate(segments)]
    slicerio.write_segmentation(str(path), seg)
