"""Tissue entries of a scene: structures of its segmentation with their own friction and
compression.

Scene key ``tissue`` (structures by name or label value of the first segmentation obstacle's
image; each structure in one entry only)::

    tissue: [{labels: [lung], mu: 0.23, f_c: 47.7}, {labels: [3], mu_rot: 0.2, mu_norot: 0.25, f_c: 60}]

:class:`TissueLookup` maps world points to the index of their entry, at the nearest voxel of a
volume on the obstacle's reach box (:mod:`.obstacle`); outside that box (no plan goes there) and
in structures no entry names, the force model's own constants hold. The volume is cached with
the obstacle's field.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from ..validate import mapping, no_unknown_keys, number, require
from ..world.obstacles import Obstacle
from .grid import voxel_lookup
from .obstacle import SegmentationObstacle, label_list


def _segmentation_of(obstacles: Sequence[Obstacle]) -> SegmentationObstacle | None:
    return next((o for o in obstacles if isinstance(o, SegmentationObstacle)), None)


def check_tissue(source: str, raw: Any, obstacles: Sequence[Obstacle]) -> list[dict[str, Any]]:
    """The scene's ``tissue`` list, validated and normalised (module docstring)."""
    if not isinstance(raw, list):
        raise InputError(source, "tissue", "expected a list")
    seg = _segmentation_of(obstacles)
    if seg is None and raw:
        raise InputError(source, "tissue", "needs a segmentation obstacle (its image holds the structures)")
    seen: set[tuple[int, int]] = set()
    out = []
    for i, entry in enumerate(raw):
        f = f"tissue[{i}]"
        entry = mapping(source, f, entry)
        no_unknown_keys(source, entry, {"labels", "mu", "mu_rot", "mu_norot", "f_c"}, f + ".")
        labels = label_list(source, f + ".labels", require(source, entry, "labels", f + "."))
        for s in seg.segmentation.find(labels, source, f"{f}.labels"):
            if (s.layer, s.value) in seen:
                raise InputError(source, f + ".labels", f"structure {s.name!r} is in an earlier entry")
            seen.add((s.layer, s.value))
        item: dict[str, Any] = {"labels": labels}
        if "mu" in entry:
            if "mu_rot" in entry or "mu_norot" in entry:
                raise InputError(source, f + ".mu", "give mu or mu_rot and mu_norot, not both")
            item["mu"] = number(source, f + ".mu", entry["mu"], minimum=0.0)
        else:
            for key in ("mu_rot", "mu_norot"):
                item[key] = number(source, f"{f}.{key}", require(source, entry, key, f + "."), minimum=0.0)
        item["f_c"] = number(source, f + ".f_c", require(source, entry, "f_c", f + "."), minimum=0.0)
        out.append(item)
    return out


class TissueLookup:
    """Which ``tissue`` entry each world point lies in (module docstring)."""

    def __init__(self, obstacle: SegmentationObstacle, tissue: Sequence[dict[str, Any]]) -> None:
        self.tissue = tuple(tissue)
        seg = obstacle.segmentation
        box = obstacle.box()
        groups = [seg.find(t["labels"], "scene", "tissue") for t in self.tissue]
        key = {"tissue": seg.content, "box": [[s.start, s.stop] for s in box],
               "entries": [[[s.name, s.value, s.layer] for s in g] for g in groups]}
        hit = obstacle.cache.load(key)
        if hit is None:
            volume = np.zeros(tuple(s.stop - s.start for s in box), np.uint8)
            for n, group in enumerate(groups):
                volume[seg.mask(group, box) & (volume == 0)] = n + 1
            obstacle.cache.store(key, {"tissue": volume}, {"image": str(obstacle.path)})
        else:
            volume = hit[0]["tissue"]
        self.volume = volume
        self.affine = obstacle.volumes()["affine"]

    def tissue_at(self, points: np.ndarray) -> np.ndarray:
        """Index (m,) into ``tissue`` of each point (m, 3); -1 where no entry holds it."""
        return voxel_lookup(self.volume, self.affine, points, 0) - 1


def tissue_lookup(obstacles: Sequence[Obstacle], tissue: Sequence[dict[str, Any]]) -> TissueLookup | None:
    """The lookup of a scene's (checked) tissue list, or None without tissue entries."""
    seg = _segmentation_of(obstacles)
    if not tissue or seg is None:
        return None
    return TissueLookup(seg, tissue)
