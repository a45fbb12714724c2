"""Named anatomical structures on one voxel grid: what every segmentation reader returns.

A :class:`Segmentation` (:func:`needle_ompl.anatomy.reading.read_segmentation`) holds the grid
(4x4 voxel-centre index -> RAS mm affine, shape) and its :class:`Structure` list, and loads
voxels lazily: a structure's mask is read when asked for, optionally only inside an index box,
so a folder of a hundred CT-sized masks costs only the masks a scene uses. The readers
(:mod:`.label_map`, :mod:`.seg_nrrd`, :mod:`.mask_folder`) build it; this module imports none
of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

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
