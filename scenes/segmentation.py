"""Label-map segmentations (NIfTI, NRRD) as obstacles and tissue in world millimetres.

**World frame.** Every image is converted once, at load time, to the project's image world
frame: **RAS+ millimetres** (+x toward the patient's left, +y anterior, +z superior), the
NIfTI convention. A :class:`LabelMap` holds the label array in
index order (i, j, k) and the 4x4 affine taking the index of a voxel *centre* to RAS mm:

- NIfTI (``.nii``, ``.nii.gz``, nibabel): the header's best affine (sform if its code > 0,
  else qform), already RAS; a file with neither code set has no world frame and is rejected.
- NRRD (``.nrrd``, ``.nhdr``, pynrrd): ``space directions`` (one row per axis),
  ``space origin`` and ``space``; ``left-posterior-superior`` (LPS, DICOM/ITK), ``left-anterior-
  superior`` and ``right-anterior-superior`` are supported and mapped to RAS by
  RAS = diag(-1, -1, 1) LPS (diag(-1, 1, 1) for LAS).
- DICOM series (a folder of slices, pydicom): ImagePositionPatient, ImageOrientationPatient
  and PixelSpacing, LPS mapped to RAS the same way (:mod:`needle_ompl.scenes.dicom_series`).

The same anatomy written as NIfTI and as NRRD therefore imports to the same world positions.

**Scene entry** (``type: segmentation``)::

    {type: segmentation, image: lung.nii.gz, labels: [4, 5, 6], representation: distance_field}

``image`` is relative to the scene file's folder (or absolute); ``labels`` are the obstacle
labels; ``representation`` is ``distance_field`` (default: a voxel signed distance field,
:mod:`needle_ompl.distance_field`) or ``mesh`` (marching-cubes surfaces in an fcl BVH,
:mod:`needle_ompl.mesh_world`). The distance field is the default: in the lung phantom it answers
~7 M point queries/s and ~0.5 M planner arc checks/s, against ~12 k and ~3.4 k for the fcl
tube (``scripts/bench_collision.py``), with the same voxel-level accuracy (both agree with
analytic spheres to within a voxel); the mesh is the one to use for exact surfaces.

**Tissue** (top-level scene key ``tissue``, labels of the first segmentation's image)::

    tissue: [{labels: [3], mu: 0.23, f_c: 47.7}, {labels: [1], mu_rot: 0.2, mu_norot: 0.25, f_c: 60}]

:class:`TissueLookup` maps world points to the index of their tissue entry (nearest voxel).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from needle_ompl.collision import CollisionWorld, WorldObstacle
from needle_ompl.errors import InputError
from needle_ompl.obstacles import Obstacle, register_obstacle_type
from needle_ompl.validate import mapping, no_unknown_keys, number, require

REPRESENTATIONS = ("distance_field", "mesh")
DEFAULT_REPRESENTATION = "distance_field"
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

    def world_to_index(self, points: np.ndarray) -> np.ndarray:
        """Continuous index coordinates (m, 3) of world points (m, 3)."""
        inv = np.linalg.inv(self.affine)
        return np.asarray(points, float).reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]

    def labels_at(self, points: np.ndarray) -> np.ndarray:
        """Label of the nearest voxel of each point; -1 outside the grid."""
        idx = np.rint(self.world_to_index(points)).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < np.array(self.data.shape)), axis=1)
        out = np.full(idx.shape[0], -1, np.int64)
        out[ok] = self.data[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World box (low, high) holding every voxel (centres +- half a voxel)."""
        corners = np.array([[i, j, k] for i in (-0.5, self.data.shape[0] - 0.5)
                             for j in (-0.5, self.data.shape[1] - 0.5)
                             for k in (-0.5, self.data.shape[2] - 0.5)])
        world = corners @ self.affine[:3, :3].T + self.affine[:3, 3]
        return world.min(axis=0), world.max(axis=0)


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
        from needle_ompl.scenes.dicom_series import read_dicom_series

        data, affine = read_dicom_series(path)
    elif name.endswith((".nii", ".nii.gz")):
        data, affine = _read_nifti(path)
    elif name.endswith((".nrrd", ".nhdr")):
        data, affine = _read_nrrd(path)
    elif name.endswith(".dcm"):
        raise InputError(path, "", "a DICOM series is read from its folder: name the folder, not a slice")
    else:
        raise InputError(path, "", "unknown image format (expected .nii, .nii.gz, .nrrd, .nhdr "
                         "or a DICOM series folder)")
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(path, "affine", "voxel-to-world transform is not invertible")
    data = _integer_labels(path, data)
    data.flags.writeable = False
    return LabelMap(data, affine, path)


def _read_nifti(path: str) -> tuple[np.ndarray, np.ndarray]:
    import nibabel as nib

    try:
        img = nib.load(path)
    except Exception as exc:  # nibabel raises many types for a corrupt file
        raise InputError(path, "", f"cannot read NIfTI: {exc}") from None
    header = img.header
    if int(header["sform_code"]) <= 0 and int(header["qform_code"]) <= 0:
        raise InputError(path, "sform_code", "neither sform nor qform is set: no world frame")
    data = np.asanyarray(img.dataobj)
    return data, np.asarray(img.affine, float)


def _read_nrrd(path: str) -> tuple[np.ndarray, np.ndarray]:
    import nrrd

    try:
        data, header = nrrd.read(path)
    except Exception as exc:  # pynrrd raises NRRDError, ValueError, OSError ...
        raise InputError(path, "", f"cannot read NRRD: {exc}") from None
    if "space" not in header:
        raise InputError(path, "space", "missing: the file names no patient frame")
    space = str(header["space"]).lower()
    if space not in _NRRD_TO_RAS:
        raise InputError(path, "space", f"unsupported {header['space']!r} (use LPS, LAS or RAS)")
    if "space directions" not in header:
        raise InputError(path, "space directions", "missing")
    dirs = np.asarray(header["space directions"], float)
    if dirs.shape != (3, 3) or not np.all(np.isfinite(dirs)):
        raise InputError(path, "space directions", "expected three finite 3-vectors (a 3-D label map)")
    if abs(np.linalg.det(dirs)) < 1e-12:
        raise InputError(path, "space directions", "not invertible")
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
    return np.ascontiguousarray(data, np.int32)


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


def surface_mesh(mask: np.ndarray, affine: np.ndarray, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward-wound surface (vertices (n, 3) world mm, faces (m, 3)) of a boolean mask.

    Marching cubes at level 0.5 runs in index space on the mask cropped to its bounding box and
    padded with one free voxel (so surfaces at the image border close), every ``step`` voxels
    (1 for collision; coarser steps make lighter meshes for drawing), then the full affine
    maps the vertices to world mm. An affine with negative determinant reverses the winding, so
    the faces are flipped then; the enclosed volume is checked positive (outward normals).
    """
    import trimesh
    from skimage import measure

    hit = np.argwhere(mask)
    lo, hi = hit.min(axis=0), hit.max(axis=0) + 1
    box = np.pad(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], 1).astype(np.float32)
    verts, faces, _, _ = measure.marching_cubes(box, level=0.5, step_size=step)
    idx = verts + lo - 1.0
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    if np.linalg.det(affine[:3, :3]) < 0:
        faces = faces[:, ::-1]
    mesh = trimesh.Trimesh(world, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


class SegmentationObstacle(WorldObstacle):
    """The voxels of ``labels`` in a label-map image, as one obstacle.

    ``image`` is the path as the scene file writes it, ``path`` the resolved file.
    """

    def __init__(self, image: str, path: Path, labels: Sequence[int],
                 representation: str = DEFAULT_REPRESENTATION, source: str = "scene",
                 field: str = "obstacles[0]") -> None:
        if representation not in REPRESENTATIONS:
            raise InputError(source, field + ".representation",
                             f"unknown {representation!r} (known: {', '.join(REPRESENTATIONS)})")
        self.image = image
        self.path = Path(path)
        self.labels = tuple(int(v) for v in labels)
        self.representation = representation
        self.label_map = read_label_map(self.path)
        present = set(np.unique(self.label_map.data).tolist())
        missing = [v for v in self.labels if v not in present]
        if missing:
            raise InputError(source, field + ".labels", f"label(s) {missing} not in {self.path} "
                             f"(present: {sorted(present)})")
        if set(self.labels) >= present:
            raise InputError(source, field + ".labels", f"every voxel of {self.path} is an obstacle")

    def mask(self) -> np.ndarray:
        """Boolean obstacle mask on the image grid."""
        return np.isin(self.label_map.data, self.labels)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where the nearest voxel of a point is an obstacle voxel."""
        return np.isin(self.label_map.labels_at(points), self.labels)

    def mesh(self, step: int = 3):
        """A display surface (trimesh, world mm), marching cubes every ``step`` voxels."""
        import trimesh

        return trimesh.Trimesh(*surface_mesh(self.mask(), self.label_map.affine, step), process=False)

    def world(self) -> CollisionWorld:
        st = self.path.resolve().stat()
        return _world(str(self.path.resolve()), st.st_mtime_ns, self.labels, self.representation)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        return self.world().clearance(points)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "segmentation", "image": self.image, "labels": list(self.labels),
                "representation": self.representation}


@functools.lru_cache(maxsize=8)
def _world(path: str, mtime_ns: int, labels: tuple[int, ...], representation: str  # noqa: ARG001
           ) -> CollisionWorld:
    """One world per (file version, labels, representation), shared by every scene load."""
    return build_world(SegmentationObstacle(path, Path(path), labels, representation))


def build_world(obstacle: SegmentationObstacle) -> CollisionWorld:
    """A new (uncached) world of a segmentation obstacle in its representation."""
    affine = obstacle.label_map.affine
    if obstacle.representation == "mesh":
        from needle_ompl.mesh_world import MeshWorld

        verts, faces = surface_mesh(obstacle.mask(), affine)
        return MeshWorld(verts, faces, obstacle.contains)
    from needle_ompl.distance_field import DistanceFieldWorld

    return DistanceFieldWorld.from_mask(obstacle.mask(), affine)


def _int_list(source: str, field: str, value: Any) -> list[int]:
    if not isinstance(value, list) or not value:
        raise InputError(source, field, f"expected a non-empty list of labels, got {value!r}")
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InputError(source, f"{field}[{i}]", f"expected a label >= 0, got {v!r}")
    return [int(v) for v in value]


def _parse(source: str, field: str, obj: dict[str, Any], base_dir: Path | None) -> Obstacle:
    no_unknown_keys(source, obj, {"type", "image", "labels", "representation"}, field + ".")
    image = require(source, obj, "image", field + ".")
    if not isinstance(image, str) or not image:
        raise InputError(source, field + ".image", f"expected a file path, got {image!r}")
    path = Path(image)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if not path.exists():
        raise InputError(source, field + ".image", f"no such file {path}")
    labels = _int_list(source, field + ".labels", require(source, obj, "labels", field + "."))
    rep = obj.get("representation", DEFAULT_REPRESENTATION)
    return SegmentationObstacle(image, path, labels, str(rep), source, field)


register_obstacle_type("segmentation", _parse)


def check_tissue(source: str, raw: Any, obstacles: Sequence[Obstacle]) -> list[dict[str, Any]]:
    """The scene's ``tissue`` list, validated and normalised; labels must be in the image of the
    first segmentation obstacle and appear in one entry only."""
    if not isinstance(raw, list):
        raise InputError(source, "tissue", "expected a list")
    seg = next((o for o in obstacles if isinstance(o, SegmentationObstacle)), None)
    if seg is None and raw:
        raise InputError(source, "tissue", "needs a segmentation obstacle (its image holds the labels)")
    present = set(np.unique(seg.label_map.data).tolist()) if seg is not None else set()
    seen: set[int] = set()
    out = []
    for i, entry in enumerate(raw):
        f = f"tissue[{i}]"
        entry = mapping(source, f, entry)
        no_unknown_keys(source, entry, {"labels", "mu", "mu_rot", "mu_norot", "f_c"}, f + ".")
        labels = _int_list(source, f + ".labels", require(source, entry, "labels", f + "."))
        for v in labels:
            if v not in present:
                raise InputError(source, f + ".labels", f"label {v} not in {seg.path}")
            if v in seen:
                raise InputError(source, f + ".labels", f"label {v} is in an earlier entry")
            seen.add(v)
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
    """Which ``tissue`` entry each world point lies in (nearest voxel of the label map)."""

    def __init__(self, label_map: LabelMap, tissue: Sequence[dict[str, Any]]) -> None:
        self.label_map = label_map
        self.tissue = tuple(tissue)
        top = max([int(label_map.data.max()), *(v for t in self.tissue for v in t["labels"])])
        self._lut = np.full(top + 2, -1, np.int64)  # the last slot serves points off the grid
        for n, t in enumerate(self.tissue):
            self._lut[t["labels"]] = n

    def tissue_at(self, points: np.ndarray) -> np.ndarray:
        """Index (m,) into ``tissue`` of each point (m, 3); -1 where no entry holds its label
        (obstacles, background, or outside the image)."""
        return self._lut[self.label_map.labels_at(points)]


def tissue_lookup(obstacles: Sequence[Obstacle], tissue: Sequence[dict[str, Any]]) -> TissueLookup | None:
    """The lookup of a scene's (checked) tissue list, or None without tissue entries."""
    seg = next((o for o in obstacles if isinstance(o, SegmentationObstacle)), None)
    if not tissue or seg is None:
        return None
    return TissueLookup(seg.label_map, tissue)
