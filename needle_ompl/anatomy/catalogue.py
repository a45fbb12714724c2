"""Open a segmentation by its header facts, from the field cache when its files are unchanged.

Which structures a file has (names, label values, layers, colours) and its grid (affine,
shape) are all a scene needs to be checked; for a label map they take a full read of the
voxels (which labels occur). :func:`open_segmentation` hashes the files' bytes and, when the
cache holds the catalogue of that content, returns a :class:`Segmentation` whose voxels are
read only if a layer is asked for (a field or tissue volume missing from the cache).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from .field_cache import FieldCache, content_hash
from .grid import Box
from .reading import read_segmentation, source_files
from .structures import Segmentation, Structure


def open_segmentation(path: Path, label_names: Path | None, cache: FieldCache) -> Segmentation:
    """The segmentation of ``path`` (named by ``label_names`` for a label map), with
    ``content`` set to the hash of its files."""
    files = source_files(path) + ([label_names] if label_names is not None else [])
    content = content_hash(files)
    key = {"catalogue": content}
    hit = cache.load(key)
    if hit is not None:
        meta = hit[1]
        structures = tuple(Structure(s["name"], s["value"], s["layer"],
                                     None if s["colour"] is None else tuple(s["colour"]))
                           for s in meta["structures"])
        return Segmentation(str(path), np.array(meta["affine"], float), tuple(meta["shape"]),
                            structures, functools.partial(_read_layer, path, label_names, content),
                            meta["kind"], content)
    seg = _reader(path, label_names, content)
    cache.store(key, {}, {"affine": seg.affine.tolist(), "shape": list(seg.shape), "kind": seg.kind,
                          "structures": [dataclasses.asdict(s) for s in seg.structures]})
    return seg


def _read_layer(path: Path, label_names: Path | None, content: str, index: int, box: Box | None
                ) -> np.ndarray:
    return _reader(path, label_names, content).layer(index, box)


@functools.lru_cache(maxsize=2)
def _reader(path: Path, label_names: Path | None, content: str) -> Segmentation:
    """The segmentation read from its files, once per content in a process (a command that
    opens it twice, as ``scene from-segmentation`` does, reads it once)."""
    return dataclasses.replace(read_segmentation(path, label_names), content=content)
