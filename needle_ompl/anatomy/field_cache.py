"""An on-disk cache of the collision fields built from segmentations.

An entry is the folder ``<scene folder>/.needle-ompl-cache/<digest>/`` of ``.npy`` arrays and a
``meta.json``, where the digest covers everything the entry depends on: the content hash of the
image files it was computed from (BLAKE2b of their bytes), the structures, the grid, the crop
box, the representation and the field's own parameters. A changed image hashes differently, so
its field is rebuilt; an unchanged one is memory-mapped instead of recomputed (so the workers of
a study share one copy through the page cache). An entry appears whole or not at all (written
under a temporary name, then renamed). When the folder cannot be written, the field stays in
memory and one line on stderr says so.

``COUNTS`` counts builds and loads (``built``, ``loaded``) for tests and benchmarks.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

CACHE_DIR = ".needle-ompl-cache"
FORMAT = 1
COUNTS = {"built": 0, "loaded": 0}
_CHUNK = 1 << 22
_UNWRITABLE: set[Path] = set()
"""Cache folders found unwritable in this process (noted once)."""


def content_hash(files: Iterable[Path]) -> str:
    """BLAKE2b of the files' bytes (in the given order, each with its name)."""
    h = hashlib.blake2b(digest_size=20)
    for f in files:
        h.update(Path(f).name.encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                h.update(chunk)
    return h.hexdigest()


def digest(key: dict[str, Any]) -> str:
    """A short stable name for a key (a JSON-serialisable dict)."""
    text = json.dumps({"format": FORMAT, **key}, sort_keys=True, separators=(",", ":"))
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


class FieldCache:
    """Named arrays by key in ``<folder>/.needle-ompl-cache``."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder) / CACHE_DIR

    def entry(self, key: dict[str, Any]) -> Path:
        return self.folder / digest(key)

    def load(self, key: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
        """The stored (arrays as read-only memory maps, meta) of ``key``, or None when absent."""
        entry = self.entry(key)
        if not (entry / "meta.json").is_file():
            return None
        try:
            meta = json.loads((entry / "meta.json").read_text())
            arrays = {f.stem: np.load(f, mmap_mode="r", allow_pickle=False) for f in entry.glob("*.npy")}
        except (OSError, ValueError):
            return None
        COUNTS["loaded"] += 1
        return arrays, meta

    def store(self, key: dict[str, Any], arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> bool:
        """Write an entry whole; False, with a one-line note on stderr, if it cannot be written."""
        entry = self.entry(key)
        COUNTS["built"] += 1
        if self.folder in _UNWRITABLE:
            return False
        try:
            self.folder.mkdir(exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=self.folder, prefix=".tmp-"))
            try:
                for name, value in arrays.items():
                    np.save(tmp / f"{name}.npy", np.ascontiguousarray(value), allow_pickle=False)
                (tmp / "meta.json").write_text(json.dumps(meta))
                os.replace(tmp, entry)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        except OSError as exc:
            if entry.is_dir():  # another process stored the same entry first
                return True
            _UNWRITABLE.add(self.folder)
            print(f"note: cannot write the field cache in {self.folder} ({exc.strerror or exc}); "
                  "keeping the field in memory", file=sys.stderr)
            return False
        return True
