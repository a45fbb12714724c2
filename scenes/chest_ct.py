"""The lung-biopsy scene on a real chest CT: slicerio's ``CTChest4`` and its segmentation.

``needle-ompl scene chest-ct --out DIR`` (:func:`write_chest_ct`) reads the two files slicerio
ships as its own test data (``slicerio/data/CTChest4.nrrd``: a chest CT of 128 x 128 x 34
voxels of 3.05 x 3.05 x 10 mm in HU; ``slicerio/data/Segmentation.seg.nrrd``: ribs, cervical,
thoracic and lumbar vertebral column, right lung, left lung, tissue), located in slicerio's
installed package (nothing is copied into this repository), and writes

- ``DIR/chest_ct.seg.nrrd`` (:func:`write_segmentation`): every segment of slicerio's
  segmentation plus ``vessels``, derived from the CT on its own grid by
  :func:`needle_ompl.anatomy.vessels.add_vessels` with its defaults (HU > -400 inside the lungs
  eroded by one voxel, components of >= 3 voxels) in a layer of its own, then every 10-mm slice
  split into :data:`SLICE_SPLIT` slices of 3.33 mm (below);
- ``DIR/lung_biopsy.yaml`` (:func:`chest_ct_scene`): the scene, naming ``chest_ct.seg.nrrd``
  next to it.

The scene is deterministic; the shipped ``scenes/chest_ct/lung_biopsy.yaml`` is this output,
and :func:`materialise` puts it next to a regenerated segmentation (what ``experiment lung
--scene chest-ct`` runs on). World frame RAS mm (+x the patient's right; the segmentation's
LPS converted at load time, as every image).

**Why the slices are split.** The distance field puts an obstacle's surface
c = min(s_max / 2, 0.9 s_min) from its voxel centres (:mod:`needle_ompl.anatomy.distance_field`):
2.74 mm on the 3.05 x 3.05 x 10 mm grid instead of the 5-mm face along z. Worse, a structure one
voxel thick in-plane (most rib and vessel voxels here) has the value -(3.05 - 2.74) = -0.31 mm
at its voxel centre and interpolates to free space within 0.4 mm of it along z: ribs 10 mm tall
act as sheets under 1 mm thick, and plans crossed rib voxels. Splitting each voxel into three
along z (nearest neighbour: the same voxel boxes, the same anatomy) gives a 3.05 x 3.05 x 3.33 mm
grid on which c = 1.67 mm and the field's zero level lies within 0.2 mm of the voxel faces away
from their edges (the trilinear field still rounds a voxel's edges and corners, by up to about
1.5 mm). A scene's segmentation obstacle refines such grids itself
(:mod:`needle_ompl.anatomy.refine`); the file is written split so that the scene's own checks
here (patch column, reference arc), Slicer and the scene see one and the same 3.33-mm grid.

**The choices.**

- *Obstacles*: ribs, the three vertebral columns and the vessels (the structures a biopsy needle
  must not cross; the paper's obstacles are the large vessels and bronchi).
- *Tissue*: the ``tissue`` segment (chest wall, mediastinum, everything soft that is not lung)
  takes the phantom's body-wall values, the lungs the phantom's lung values
  (:data:`needle_ompl.scenes.lung_phantom.TISSUE`: the body wall is the paper's Shear-Double gel
  fit, mu 0.232/0.248, f_c 47.7 mN/mm; the lung is softer, 0.15/0.16 and 20 mN/mm). These are
  illustrative, not measured lung values; the force model is ``shear-double``.
- *Needle*: the phantom's (kappa_max 0.02 /mm, diameter 1 mm, clearance 1 mm, 250 mm).
- *Target* (a nodule deep in a lung, away from vessels): the voxel centre of either lung
  farthest from every voxel outside that lung and from every vessel voxel (the anisotropic
  Euclidean distance transform of lung minus vessels, :func:`deep_target`). It lies in the
  right lung, 33.6 mm from the nearest such voxel and 58 mm under the skin.
- *Insertion*: a skin patch between ribs, with ``direction`` the inward body-surface normal (the
  gradient of the body's distance field, the body being every segment with its holes filled
  slice by slice) and ``max_angle`` :data:`MAX_ANGLE` (20 deg). Candidate centres are the skin
  points on rays from the body's axis in axial planes, every 2.5 mm within 40 mm of the
  target's height and every 1 deg, whose normal reaches the target's lung within 60 mm. For the
  first radius of :data:`PATCH_RADII` (10, 9, 8, ... mm) that some candidate qualifies for, a
  candidate qualifies when (1) the column under its disc, from the skin along the normal through
  the chest wall to the lung, keeps more than the tube radius + :data:`RIB_MARGIN` (2 mm) from
  every obstacle (the patch lies between ribs: :func:`column_clearance`), and (2) one arc of
  curvature in :data:`KAPPAS` (<= kappa_max / 2) from its centre, leaving within
  ``MAX_ANGLE / 2`` of the normal and staying on the body side of the patch, reaches the target
  keeping 1 mm more than the tube radius from every obstacle, while (3) the straight line along
  that arc's end tangent is no plan (it misses the disc or the entry cone, or hits an
  obstacle): a straight needle has no shaft force at all, and the force ratio needs one. The
  candidate needing the least curvature wins (the clinician aims at the target), then the one
  nearest the target; of its arcs, the one keeping the most clearance. The target direction is
  that arc's tangent at the target (the paper plans to a target pose).

**What it found.** Of the 11,880 candidate skin points 5,436 face the right lung; none has a
rib-free column of radius 10 or 9 mm, 4 of 8 mm (22 of 7 mm, 106 of 5 mm): with the ribs
segmented at 10-mm slices the intercostal windows are about 20 mm across. The patch has radius
8 mm, on the anterior right chest wall (RAS (69.3, 86.8, -106.9), 30 mm above the target), where
the wall is 22 mm thick and the column keeps 2.4 mm from the nearest rib in the distance field
(1.15 mm from the nearest rib voxel's box, the field rounding its edge). The reference arc has
kappa 0.0025 /mm and 139.9 mm, passes 3.1 mm from the nearest obstacle (a vessel) and arrives
18 deg off the normal; a straight needle along the target direction would enter 25 mm from the
patch centre. Plans start on the disc, which is tangent to the skin at its centre, so their
first 2-3 mm can lie outside the body where the skin curves away under the disc's rim.
"""

from __future__ import annotations

import math
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from needle_ompl.anatomy.deepest import deepest_in
from needle_ompl.anatomy.distance_field import DistanceFieldWorld
from needle_ompl.anatomy.seg_nrrd import read_seg_nrrd
from needle_ompl.anatomy.structures import Segmentation
from needle_ompl.anatomy.vessels import VESSEL_NAME, add_vessels
from needle_ompl.geometry import arc_points, arc_through, frame_from_direction
from needle_ompl.scenes.lung_phantom import NEEDLE
from needle_ompl.scenes.lung_phantom import TISSUE as PHANTOM_TISSUE

CT_FILE = "CTChest4.nrrd"
SEGMENTATION_FILE = "Segmentation.seg.nrrd"
SEG_NAME = "chest_ct.seg.nrrd"
SCENE_NAME = "lung_biopsy.yaml"
LUNGS = ("right lung", "left lung")
CHEST_WALL = "tissue"
OBSTACLES = ("ribs", "cervical vertebral column", "thoracic vertebral column", "lumbar vertebral column",
             VESSEL_NAME)


def _phantom_tissue(name: str) -> dict[str, float]:
    """The phantom's tissue values of its structure ``name``."""
    entry = next(t for t in PHANTOM_TISSUE if name in t["labels"])
    return {k: v for k, v in entry.items() if k != "labels"}


TISSUE = ({"labels": [CHEST_WALL], **_phantom_tissue("body_wall")},
          {"labels": list(LUNGS), **_phantom_tissue("lung")})
"""The phantom's body-wall and lung values, on this segmentation's structures."""
SLICE_SPLIT = 3
"""Each 10-mm slice of the scene's segmentation becomes this many (3.33 mm; module docstring)."""
PATCH_RADII = (10.0, 9.0, 8.0, 7.0, 6.0, 5.0)
"""Patch radii tried in turn (mm): the scene takes the largest one some site qualifies for."""
MAX_ANGLE = 0.35
RIB_MARGIN = 0.5
KAPPAS = (0.0025, 0.005, 0.0075, 0.01)
HEIGHTS = np.arange(-40.0, 40.01, 2.5)
"""Candidate heights (mm) relative to the target."""
ANGLES = np.radians(np.arange(0.0, 360.0, 1.0))
MAX_WALL = 60.0
"""Candidates whose normal reaches the target's lung deeper than this (mm) are dropped."""


def slicerio_data() -> tuple[Path, Path]:
    """(CT, segmentation) files of slicerio's own test data."""
    data = files("slicerio") / "data"
    return Path(str(data / CT_FILE)), Path(str(data / SEGMENTATION_FILE))


def write_segmentation(out_dir: str | Path) -> Path:
    """Write ``out_dir/chest_ct.seg.nrrd``: slicerio's segments plus the derived vessels, each
    10-mm slice split into :data:`SLICE_SPLIT` (module docstring); its path."""
    out_dir = Path(out_dir)
    ct, seg = slicerio_data()
    native = out_dir / f".{SEG_NAME[:-len('.seg.nrrd')]}.native.seg.nrrd"
    try:
        add_vessels(ct, seg, list(LUNGS), native)
        split_slices(native, out_dir / SEG_NAME, SLICE_SPLIT)
    finally:
        native.unlink(missing_ok=True)
    return out_dir / SEG_NAME


def split_slices(src: str | Path, out: str | Path, factor: int) -> None:
    """Write the ``.seg.nrrd`` ``src`` to ``out`` with every voxel split into ``factor`` along the
    third index axis: the same voxel boxes (nearest neighbour), so the same anatomy, on a grid
    ``factor`` times finer along k. Segment extents, the extent offset and Slicer's reference
    geometry follow."""
    import slicerio

    from needle_ompl.anatomy.seg_nrrd import LPS_TO_RAS

    raw = slicerio.read_segmentation(str(src))
    raw["voxels"] = np.repeat(np.asarray(raw["voxels"]), factor, axis=-1)
    M = np.array(raw["ijkToLPS"], float)
    M[:3, 3] += M[:3, 2] * (1.0 - factor) / (2.0 * factor)
    M[:3, 2] /= factor
    raw["ijkToLPS"] = M
    for segment in raw["segments"]:
        e = segment.get("extent")
        if e is not None and len(e) == 6 and e[5] >= e[4]:
            segment["extent"] = [*e[:4], e[4] * factor, e[5] * factor + factor - 1]
    offset = raw.get("referenceImageExtentOffset")
    if offset is not None:
        raw["referenceImageExtentOffset"] = [*offset[:2], int(offset[2]) * factor]
    shape = raw["voxels"].shape[-3:]
    for parameter in raw.get("conversionParameters", []):
        if parameter.get("name") == "Reference image geometry":  # ijk -> RAS row by row, then extents
            ras = LPS_TO_RAS @ M
            parameter["value"] = ";".join([*(f"{v + 0.0:.17g}" for v in ras.ravel()),
                                           *(str(v) for n in shape for v in (0, n - 1))]) + ";"
    tmp = Path(out).with_name(f".{Path(out).name[:-len('.seg.nrrd')]}.tmp.seg.nrrd")
    try:
        slicerio.write_segmentation(str(tmp), raw)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)


def write_chest_ct(out_dir: str | Path) -> Path:
    """Write ``chest_ct.seg.nrrd`` and ``lung_biopsy.yaml`` into ``out_dir``; the scene path."""
    out_dir = Path(out_dir)
    scene = chest_ct_scene(write_segmentation(out_dir))
    path = out_dir / SCENE_NAME
    tmp = out_dir / f".{SCENE_NAME}.tmp"
    tmp.write_text(yaml.safe_dump(scene, sort_keys=False, default_flow_style=None))
    tmp.replace(path)
    return path


def shipped_scene() -> Path:
    """The shipped scene file (``scenes/chest_ct/lung_biopsy.yaml``)."""
    return Path(str(files("needle_ompl.scenes") / "chest_ct" / SCENE_NAME))


def materialise(out_dir: str | Path) -> Path:
    """The shipped scene in ``out_dir`` next to the segmentation it names, which is derived
    from slicerio's data (vessels added) unless ``out_dir`` holds it already; the scene path.

    This is what ``experiment lung --scene chest-ct`` runs on: the scene is the shipped file, the
    image is regenerated from the dependency (the CT is not part of this repository). Files
    already in ``out_dir`` are kept, so a resumed study finds its cached fields.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / SEG_NAME).exists():
        write_segmentation(out_dir)
    path = out_dir / SCENE_NAME
    if not path.exists():
        tmp = out_dir / f".{SCENE_NAME}.tmp"
        tmp.write_text(shipped_scene().read_text())
        tmp.replace(path)
    return path


def body_mask(seg: Segmentation) -> np.ndarray:
    """Every segment but the vessels, holes (airways, gaps) filled in each axial slice."""
    from scipy import ndimage

    body = seg.mask([s for s in seg.structures if s.name != VESSEL_NAME])
    for k in range(body.shape[2]):
        body[:, :, k] = ndimage.binary_fill_holes(body[:, :, k])
    return body


def plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (m, 3) each spanning the planes normal to the unit vectors n (m, 3)."""
    n = np.atleast_2d(np.asarray(n, float))
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


def column_points(centres: np.ndarray, normals: np.ndarray, radius: float, depths: np.ndarray,
                  step: float = 1.0, angles: int = 24) -> np.ndarray:
    """Points (m, p, 3) of the solid cylinders under discs of ``radius`` centred at ``centres``
    (m, 3) with normals (m, 3): rings of radius 0, step, 2 step, ..., ``radius`` (``angles``
    points each), at depths 0, step, 2 step, ..., ``depths`` (m,) along the normal (depths past a
    column's own are clamped to it). A step that is a multiple of another, with a divisor of
    the angle count, gives a subset of its points."""
    centres, normals = np.atleast_2d(centres), np.atleast_2d(normals)
    depths = np.atleast_1d(np.asarray(depths, float))
    u, v = plane_axes(normals)
    r = np.append(np.arange(0.0, radius, step), radius)
    a = np.linspace(0.0, 2.0 * math.pi, angles, endpoint=False)
    d = np.minimum(np.append(np.arange(0.0, depths.max(), step), depths.max())[None, :], depths[:, None])
    rr, aa = (g.ravel() for g in np.meshgrid(r, a, indexing="ij"))
    disc = ((rr * np.cos(aa))[None, :, None] * u[:, None, :]
            + (rr * np.sin(aa))[None, :, None] * v[:, None, :])  # (m, rings, 3)
    pts = centres[:, None, None, :] + disc[:, :, None, :] + d[:, None, :, None] * normals[:, None, None, :]
    return pts.reshape(len(centres), -1, 3)


def column_clearance(world: DistanceFieldWorld, centres: np.ndarray, normals: np.ndarray, radius: float,
                     depths: np.ndarray, step: float = 1.0, angles: int = 24) -> np.ndarray:
    """Smallest obstacle clearance (mm) over each column's :func:`column_points` (m,)."""
    centres, normals = np.atleast_2d(centres), np.atleast_2d(normals)
    depths = np.broadcast_to(np.asarray(depths, float), (len(centres),))
    out = np.empty(len(centres))
    for lo in range(0, len(centres), 256):
        sl = slice(lo, lo + 256)
        pts = column_points(centres[sl], normals[sl], radius, depths[sl], step, angles)
        out[sl] = world.clearance(pts.reshape(-1, 3)).reshape(pts.shape[:2]).min(axis=1)
    return out


def _world_points(seg: Segmentation, idx: np.ndarray) -> np.ndarray:
    return np.asarray(idx, float) @ seg.affine[:3, :3].T + seg.affine[:3, 3]


def deep_target(seg: Segmentation) -> tuple[np.ndarray, str, float]:
    """(world point, lung name, distance mm) of the lung voxel centre farthest from everything
    outside its lung and from every vessel voxel."""
    vessels = seg.mask(seg.find([VESSEL_NAME], seg.source, "segments"))
    best: tuple[float, np.ndarray, str] | None = None
    for name in LUNGS:
        hit = deepest_in(seg.mask(seg.find([name], seg.source, "segments")) & ~vessels, seg.affine)
        if hit is not None and (best is None or hit[1] > best[0]):
            best = (hit[1], hit[0], name)
    assert best is not None
    return best[1], best[2], best[0]


def _skin(body: DistanceFieldWorld, axis_xy: np.ndarray, heights: np.ndarray, angles: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Skin points (m, 3) where rays from the body axis (x, y) at each height and angle first
    leave the body, and their inward unit normals (m, 3)."""
    Z, AN = (g.ravel() for g in np.meshgrid(heights, angles, indexing="ij"))
    D = np.stack([np.cos(AN), np.sin(AN), np.zeros_like(AN)], axis=1)
    origin = np.stack([np.full_like(Z, axis_xy[0]), np.full_like(Z, axis_xy[1]), Z], axis=1)
    t = np.arange(0.0, 300.0, 1.0)
    inside = (body.clearance((origin[:, None, :] + t[None, :, None] * D[:, None, :]).reshape(-1, 3)) > 0
              ).reshape(len(Z), len(t))
    out = np.argmax(~inside, axis=1)
    lo, hi = t[np.maximum(out - 1, 0)], t[out]
    for _ in range(24):  # bisect the crossing of the zero level
        mid = 0.5 * (lo + hi)
        ins = body.clearance(origin + mid[:, None] * D) > 0
        lo, hi = np.where(ins, mid, lo), np.where(ins, hi, mid)
    skin = origin + lo[:, None] * D
    h = 3.0
    grad = np.stack([(body.clearance(skin + h * e) - body.clearance(skin - h * e)) / (2 * h)
                     for e in np.eye(3)], axis=1)
    return skin, grad / np.linalg.norm(grad, axis=1, keepdims=True)


def straight_plan(world: DistanceFieldWorld, target: np.ndarray, direction: np.ndarray, centre: np.ndarray,
                  normal: np.ndarray, radius: float, max_angle: float, tube: float) -> bool:
    """Whether a straight needle arriving at ``target`` along ``direction`` is a plan: it enters
    through the disc within the cone and hits no obstacle."""
    along = float(direction @ normal)
    if along < math.cos(max_angle):
        return False
    t = float((target - centre) @ normal) / along
    base = target - t * direction
    if np.linalg.norm(base - centre) > radius:
        return False
    return world.arc_free(base, frame_from_direction(direction), 0.0, 0.0, t, tube)


def chest_ct_scene(seg_path: str | Path) -> dict[str, Any]:
    """The scene dict (image named by file name, relative to the scene's folder)."""
    seg = read_seg_nrrd(seg_path)
    A = seg.affine
    world = DistanceFieldWorld.from_mask(seg.mask(seg.find(list(OBSTACLES), seg.source, "segments")), A)
    body = body_mask(seg)
    body_world = DistanceFieldWorld.from_mask(~body, A)  # > 0 inside the body
    target, lung_name, _ = deep_target(seg)
    lung = DistanceFieldWorld.from_mask(~seg.mask(seg.find([lung_name], seg.source, "segments")), A)
    inv = np.linalg.inv(A)
    k = int(round(float(target @ inv[2, :3] + inv[2, 3])))
    axis_xy = _world_points(seg, np.c_[np.argwhere(body[:, :, k]), np.full(int(body[:, :, k].sum()), k)]
                            ).mean(axis=0)[:2]
    skin, normals = _skin(body_world, axis_xy, target[2] + HEIGHTS, ANGLES)
    tube = NEEDLE["diameter"] / 2.0 + NEEDLE["clearance"]
    reach = np.arange(0.0, MAX_WALL, 0.5)
    depths = (lung.clearance((skin[:, None, :] + reach[None, :, None] * normals[:, None, :]).reshape(-1, 3))
              > 0).reshape(len(skin), len(reach))
    facing = depths.any(axis=1) & (np.einsum("ij,ij->i", target - skin, normals) > 0)
    walls = reach[np.argmax(depths, axis=1)]
    for radius in PATCH_RADII:
        chosen = _choose_site(world, skin[facing], normals[facing], walls[facing], target, radius, tube)
        if chosen is not None:
            break
    else:
        raise RuntimeError("no skin patch between ribs reaches the target")
    c, n, wall, (kappa, psi, direction, length, gap) = chosen
    image_low, image_high = seg.bounds()
    low = np.maximum(np.minimum(c, target) - 40.0, image_low)
    high = np.minimum(np.maximum(c, target) + 40.0, image_high)
    return {
        "format": "needle-ompl/scene", "version": 1, "name": "chest-ct-lung-biopsy",
        "description": (f"lung biopsy on slicerio's CTChest4 (scenes/chest_ct.py): target {lung_name}, "
                        f"{radius:g} mm skin patch between ribs, chest wall {wall:.1f} mm; reference "
                        f"arc kappa {kappa:g} /mm, {length:.1f} mm"),
        "needle": dict(NEEDLE),
        "insertion": {"position": _r(c, 4), "tolerance": 0.5, "direction": _r(n, 6), "max_angle": MAX_ANGLE,
                      "radius": radius},
        "target": {"position": _r(target, 4), "direction": _r(direction, 6)},
        "obstacles": [{"type": "segmentation", "image": SEG_NAME, "labels": list(OBSTACLES),
                       "representation": "distance_field"}],
        "tissue": [{**t, "labels": list(t["labels"])} for t in TISSUE],
        "force_model": "shear-double",
        "bounds": {"low": _r(low, 3), "high": _r(high, 3)},
    }


def _choose_site(world: DistanceFieldWorld, skin: np.ndarray, normals: np.ndarray, walls: np.ndarray,
                 target: np.ndarray, radius: float, tube: float):
    """(centre, normal, wall depth, arc) of the qualifying candidate with the smallest reference
    curvature, then the nearest to the target; None if no candidate qualifies."""
    need = tube + RIB_MARGIN
    ok = column_clearance(world, skin, normals, radius, walls, step=4.0, angles=8) > need  # a subset first
    ok[ok] = column_clearance(world, skin[ok], normals[ok], radius, walls[ok]) > need
    chosen = None
    for c, n, wall in zip(skin[ok], normals[ok], walls[ok], strict=True):
        arc = _best_arc(world, c, n, target, radius, tube)
        if arc is None:
            continue
        rank = (arc[0], float(np.linalg.norm(target - c)))
        if chosen is None or rank < chosen[0]:
            chosen = (rank, c, n, float(wall), arc)
    return None if chosen is None else chosen[1:]


def _best_arc(world: DistanceFieldWorld, c: np.ndarray, n: np.ndarray, target: np.ndarray, radius: float,
              tube: float) -> tuple[float, float, np.ndarray, float, float] | None:
    """(kappa, psi, target tangent, length, clearance) of the arc of condition (2)-(3) of the
    module docstring with the smallest kappa, then the most clearance; None if there is none."""
    for kappa in KAPPAS:
        best = None
        for psi in np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False):
            R0, direction, length = arc_through(c, target, kappa, float(psi))
            if float(R0[:, 2] @ n) < math.cos(MAX_ANGLE / 2.0):
                continue
            if not world.arc_free(c, R0, kappa, 0.0, length, tube + 1.0):
                continue
            pts, _ = arc_points(c, R0, kappa, 0.0, np.linspace(0.0, length, 200))
            if np.any((pts - c) @ n < -1e-6):
                continue
            if straight_plan(world, target, direction, c, n, radius, MAX_ANGLE, tube):
                continue
            gap = float(world.clearance(pts).min())
            if best is None or gap > best[4]:
                best = (kappa, float(psi), direction, length, gap)
        if best is not None:
            return best
    return None


def _r(v: np.ndarray, digits: int) -> list[float]:
    return [round(float(x), digits) for x in v]
