"""Segmentation structures as one scene obstacle, known where the needle can be.

**Scene entry** (``type: segmentation``)::

    {type: segmentation, image: chest.seg.nrrd, labels: [ribs, vessels, 7],
     label_names: names.json, representation: distance_field}

``image`` (relative to the scene file's folder, or absolute) is a label map (NIfTI, NRRD, a DICOM
series folder), a 3D Slicer ``.seg.nrrd`` or a folder of per-structure NIfTI masks
(:mod:`.structures`); ``labels`` names the obstacle structures by name or label value;
``label_names`` (optional, label maps only) is a names file (:mod:`.label_names`);
``representation`` is ``distance_field`` (default: a voxel signed distance field,
:mod:`.distance_field`) or ``mesh`` (marching-cubes surfaces in an fcl BVH, :mod:`.mesh_world`).

**Where it is known.** The scene binds its :class:`~.crop.Reach` (the box every point of a plan
lies in) before it is checked. The obstacle then reads its voxels inside that box grown by
``GROWTH`` mm on every side (clipped to the image), computes the field there and keeps it on the
reach box, so the field equals the whole image's wherever the distance to the nearest obstacle
(or, inside, to free space) is at most ``GROWTH``, and is at least ``GROWTH`` elsewhere: every
collision a plan can meet is seen exactly. Outside the box the field extends as described in
:mod:`.distance_field` (points there are on no plan); on thick-slice grids the field is computed
on sub-voxels (:mod:`.refine`) so thin structures keep their voxels' extent. A ``which`` volume
on the same box holds,
per voxel, 1 + the index of the obstacle structure it belongs to (0: none), for drawing each
structure in its colour and for inside tests.

**Cache.** The field (or, for ``mesh``, the surface) and ``which`` are stored in the field cache
next to the scene (:mod:`.field_cache`), keyed by the files' content hash, the structures, the
grid, the box, the representation and ``GROWTH``; a second load of the same scene reads no
voxels and, for a mesh, runs no marching cubes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..world.collision import CollisionWorld, WorldObstacle
from ..world.obstacles import Obstacle, register_obstacle_type
from .catalogue import open_segmentation
from .crop import Reach
from .distance_field import DistanceFieldWorld, max_differences, signed_distance
from .field_cache import FieldCache
from .grid import Box, box_affine, grow, index_box, voxel_lookup
from .refine import ANISOTROPY, refine, refined_affine, refinement
from .structures import Segmentation, Structure

REPRESENTATIONS = ("distance_field", "mesh")
DEFAULT_REPRESENTATION = "distance_field"
GROWTH = 15.0
"""mm of image read around the reach box: the field is exact up to this distance."""
PAD_VOXELS = 2
"""Voxels added to the reach box on each side (beyond its margin in mm)."""


class SegmentationObstacle(WorldObstacle):
    """The voxels of ``labels`` (names or label values) of a segmentation, as one obstacle.

    ``image`` is the path as the scene file writes it, ``path`` the resolved file or folder;
    ``cache_dir`` the folder whose ``.needle-ompl-cache`` holds its fields.
    """

    def __init__(self, image: str, path: Path, labels: Sequence[str | int],
                 representation: str = DEFAULT_REPRESENTATION, source: str = "scene",
                 field: str = "obstacles[0]", label_names: str | None = None,
                 cache_dir: Path | None = None) -> None:
        if representation not in REPRESENTATIONS:
            raise InputError(source, field + ".representation",
                             f"unknown {representation!r} (known: {', '.join(REPRESENTATIONS)})")
        self.image = image
        self.path = Path(path)
        self.label_names = label_names
        self.representation = representation
        self.source, self.field = source, field
        names_path = None if label_names is None else _resolve(label_names, cache_dir)
        self.cache = FieldCache(cache_dir if cache_dir is not None else self.path.parent)
        self.segmentation: Segmentation = open_segmentation(self.path, names_path, self.cache)
        self.structures: tuple[Structure, ...] = tuple(
            self.segmentation.find(list(labels), source, f"{field}.labels"))
        self.labels = tuple(labels)
        self.reach: Reach | None = None
        self._volumes: dict[str, Any] | None = None
        self._nonempty: set[str] = set()

    # -- where the needle can be ------------------------------------------------------------

    def bind_reach(self, reach: Reach) -> None:
        """Know the obstacle only inside ``reach`` (the scene calls this before its checks)."""
        self.reach = reach
        self._volumes = None

    def box(self) -> Box:
        """The index box of the grid the field covers (the whole grid without a reach)."""
        shape = self.segmentation.shape
        whole: Box = tuple(slice(0, n) for n in shape)  # type: ignore[assignment]
        if self.reach is None:
            return whole
        box = index_box(self.segmentation.affine, shape, *self.reach.world_box(), pad=PAD_VOXELS)
        if box is None:  # the image lies wholly outside the reach: keep one voxel of it
            return tuple(slice(0, 1) for _ in shape)  # type: ignore[return-value]
        return box

    def volumes(self) -> dict[str, Any]:
        """``which`` (uint8) and ``affine`` of the box, and (cached with ``which``) the distance
        field ``sdf`` (float32, mm) with its ``sdf_affine`` (the box, refined on thick-slice
        grids: :mod:`.refine`), or for ``representation: mesh`` the surface ``vertices`` and
        ``faces`` (none where the box holds no obstacle voxel)."""
        if self._volumes is None and self._cached_volumes() is None:
            box = self.box()
            arrays = self._build(box)
            self.cache.store(self._cache_key(box), arrays, {"image": str(self.path)})
            self._volumes = {**arrays, "affine": box_affine(self.segmentation.affine, box), "box": box}
        return self._volumes

    def _cache_key(self, box: Box) -> dict[str, Any]:
        return {"field": self.segmentation.content, "structures": _key(self.structures),
                "shape": list(self.segmentation.shape), "affine": _rounded(self.segmentation.affine),
                "box": [[s.start, s.stop] for s in box], "growth": GROWTH, "refine": ANISOTROPY,
                "representation": self.representation}

    def _cached_volumes(self) -> dict[str, Any] | None:
        """:meth:`volumes` when they are loaded or in the field cache (memory-mapped), else None:
        nothing is built."""
        if self._volumes is None:
            box = self.box()
            hit = self.cache.load(self._cache_key(box))
            if hit is not None:
                self._volumes = {**hit[0], "affine": box_affine(self.segmentation.affine, box), "box": box}
        return self._volumes

    def _build(self, box: Box) -> dict[str, np.ndarray]:
        """Read each layer once (whole, to tell an empty structure), keep the grown box."""
        seg = self.segmentation
        spacing = seg.spacing
        outer = grow(box, seg.shape, GROWTH / spacing)
        which = None
        for layer in sorted({s.layer for s in self.structures}):
            data = seg.layer(layer, None)
            part = np.asarray(data[outer])
            if which is None:  # in the layout of the voxels (NIfTI: Fortran), else each op strides
                which = np.zeros_like(part, np.uint8)
            for i, s in enumerate(self.structures):
                if s.layer != layer:
                    continue
                self._require_voxels(s, data)
                which[(part == s.value) & (which == 0)] = i + 1
            del data, part
        which = np.ascontiguousarray(which)
        inner = tuple(slice(b.start - o.start, b.stop - o.start) for b, o in zip(box, outer, strict=True))
        if self.representation == "mesh":  # the surface of the box's voxels; no field needed
            return {"which": np.ascontiguousarray(which[inner]), **self._surface(which[inner] > 0, box)}
        mask = which > 0
        f = refinement(spacing, mask.shape)
        fine = tuple(slice(s.start * n, s.stop * n) for s, n in zip(inner, f, strict=True))
        if mask.any() and not mask.all():
            sdf = signed_distance(refine(mask, f), spacing / f)[fine]
        else:  # no boundary within GROWTH of the box
            sdf = np.full(tuple(f * which[inner].shape), -GROWTH if mask.all() else GROWTH, np.float32)
        sdf = np.ascontiguousarray(sdf, np.float32)
        return {"sdf": sdf, "which": np.ascontiguousarray(which[inner]), "diffs": max_differences(sdf),
                "sdf_affine": refined_affine(box_affine(seg.affine, box), f)}

    def _surface(self, mask: np.ndarray, box: Box) -> dict[str, np.ndarray]:
        """Marching-cubes ``vertices`` and ``faces`` of the mask on ``box`` (none if empty)."""
        from .surface import surface_mesh

        if not mask.any():
            return {}
        vertices, faces = surface_mesh(mask, box_affine(self.segmentation.affine, box))
        return {"vertices": vertices, "faces": faces}

    # -- obstacle interface -----------------------------------------------------------------

    def which_at(self, points: np.ndarray) -> np.ndarray:
        """1 + index of the obstacle structure at the nearest voxel of each point (0: none or
        outside the box)."""
        v = self.volumes()
        return voxel_lookup(v["which"], v["affine"], points, 0)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where the nearest voxel of a point is an obstacle voxel (within the box)."""
        return self.which_at(points) > 0

    def mesh(self, step: int = 3):
        """A display surface of every obstacle structure (trimesh, world mm)."""
        import trimesh

        from .surface import surface_mesh

        v = self.volumes()
        return trimesh.Trimesh(*surface_mesh(np.asarray(v["which"]) > 0, v["affine"], step), process=False)

    def structure_meshes(self, step: int = 2) -> list[tuple[Structure, Any]]:
        """(structure, display surface) of each obstacle structure with voxels in the box."""
        import trimesh

        from .surface import surface_mesh

        v = self.volumes()
        which = np.asarray(v["which"])
        out = []
        for i, s in enumerate(self.structures):
            m = which == i + 1
            if m.any():
                out.append((s, trimesh.Trimesh(*surface_mesh(m, v["affine"], step), process=False)))
        return out

    def world(self) -> CollisionWorld:
        v = self.volumes()
        if "world" not in v:
            v["world"] = _world(self, v)
        return v["world"]

    def clearance(self, points: np.ndarray) -> np.ndarray:
        return self.world().clearance(points)

    def keeps_clear(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(m,) bool: the ball of ``radius`` around each point meets none of the structures'
        voxels (:mod:`.ball_voxels`: exact against the voxels, no distance field built).

        With the field cached and every ball inside its box, the box's cached ``which`` volume
        (every obstacle voxel of the box, as the label layers hold them) answers, and the label
        map is not read (on a CT-sized image, reading it cost a cached plan about 1 s)."""
        from .ball_voxels import balls_clear

        points = np.asarray(points, float).reshape(-1, 3)
        v = self._cached_volumes()
        if v is not None and _balls_inside(v["affine"], np.shape(v["which"]), points, radius):
            return balls_clear(np.asarray(v["which"]), v["affine"], np.arange(1, len(self.structures) + 1),
                               points, radius)
        seg = self.segmentation
        ok = np.ones(points.shape[0], bool)
        for layer in sorted({s.layer for s in self.structures}):
            data = np.asarray(seg.layer(layer, None))
            mine = [s for s in self.structures if s.layer == layer]
            for s in mine:
                self._require_voxels(s, data)
            values = np.array([s.value for s in mine], np.int64)
            ok &= balls_clear(data, seg.affine, values, points, radius)
        return ok

    def _require_voxels(self, structure: Structure, data: np.ndarray) -> None:
        """InputError unless ``structure`` has a voxel in its layer's ``data`` (checked once)."""
        if structure.name in self._nonempty or self.segmentation.kind == "label map":
            return  # (a label map's structures are the labels it holds)
        if not np.any(data == structure.value):
            raise InputError(self.source, self.field + ".labels",
                             f"structure {structure.name!r} of {self.path} has no voxels")
        self._nonempty.add(structure.name)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "segmentation", "image": self.image, "labels": list(self.labels)}
        if self.label_names is not None:
            out["label_names"] = self.label_names
        out["representation"] = self.representation
        return out


def _balls_inside(affine: np.ndarray, shape: tuple[int, ...], points: np.ndarray, radius: float) -> bool:
    """Whether every ball of ``radius`` (mm) around the world points lies within the centres of
    the voxel grid (``affine``, ``shape``), a voxel's spacing to spare."""
    inv = np.linalg.inv(np.asarray(affine, float))
    reach = radius * np.linalg.norm(inv[:3, :3], axis=1) + 1.0  # index half-extent per axis
    u = points @ inv[:3, :3].T + inv[:3, 3]
    return bool(np.all(u - reach >= 0.0) and np.all(u + reach <= np.asarray(shape, float) - 1.0))


def _world(ob: SegmentationObstacle, v: dict[str, Any]) -> CollisionWorld:
    if ob.representation == "mesh":
        from .mesh_world import MeshWorld

        if "vertices" not in v:
            return _empty_world(v)
        return MeshWorld(v["vertices"], v["faces"], ob.contains)
    return DistanceFieldWorld(v["sdf"], v["sdf_affine"], v["diffs"])


def _empty_world(v: dict[str, Any]) -> CollisionWorld:
    return DistanceFieldWorld(np.full((2, 2, 2), GROWTH, np.float32), v["affine"])


def _key(structures: Sequence[Structure]) -> list[list[Any]]:
    return [[s.name, s.value, s.layer] for s in structures]


def _rounded(affine: np.ndarray) -> list[float]:
    return [round(float(v), 6) for v in np.asarray(affine).ravel()]


def _resolve(name: str, base_dir: Path | None) -> Path:
    p = Path(name)
    return p if p.is_absolute() or base_dir is None else base_dir / p


def label_list(source: str, field: str, value: Any) -> list[str | int]:
    if not isinstance(value, list) or not value:
        raise InputError(source, field, f"expected a non-empty list of structure names or labels, "
                         f"got {value!r}")
    for i, v in enumerate(value):
        ok = (isinstance(v, str) and v.strip()) or (isinstance(v, (int, np.integer))
                                                    and not isinstance(v, bool) and v >= 0)
        if not ok:
            raise InputError(source, f"{field}[{i}]", f"expected a structure name or a label >= 0, got {v!r}")
    return [v if isinstance(v, str) else int(v) for v in value]


def _parse(source: str, field: str, obj: dict[str, Any], base_dir: Path | None) -> Obstacle:
    from ..validate import no_unknown_keys, require

    no_unknown_keys(source, obj, {"type", "image", "labels", "label_names", "representation"}, field + ".")
    image = require(source, obj, "image", field + ".")
    if not isinstance(image, str) or not image:
        raise InputError(source, field + ".image", f"expected a file path, got {image!r}")
    path = _resolve(image, base_dir)
    if not path.exists():
        raise InputError(source, field + ".image", f"no such file {path}")
    names = obj.get("label_names")
    if names is not None and (not isinstance(names, str) or not _resolve(names, base_dir).is_file()):
        raise InputError(source, field + ".label_names", f"no such file {names!r}")
    labels = label_list(source, field + ".labels", require(source, obj, "labels", field + "."))
    rep = obj.get("representation", DEFAULT_REPRESENTATION)
    return SegmentationObstacle(image, path, labels, str(rep), source, field, names, base_dir)


register_obstacle_type("segmentation", _parse)

