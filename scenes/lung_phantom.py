"""A seeded, anatomically scaled left-hemithorax phantom as a label map plus a scene file.

World frame RAS mm (as :mod:`needle_ompl.anatomy.label_map`). The chest is an elliptic
cylinder (half-axes 160 mm left-right, 110 mm antero-posterior); the label map covers its left
half (x < 0: RAS +x is the patient's right). Labels (:data:`LABELS`):

- 1 body wall and other soft tissue: skin to 15 mm deep, and everything in the body not below;
- 2 ribs: 8 mm (radial) x 11 mm (cranio-caudal) bars in the wall, 25 mm apart (14 mm gaps);
- 3 lung parenchyma: an ellipsoid (half-axes 62, 92, 115 mm) inside the wall, lateral to the
  mediastinum;
- 4 airways: trachea 18 mm across, then the left main bronchus and a bifurcating tree whose
  diameters shrink by 0.79 per generation and whose branch lengths are ~3 diameters
  (+-20 %), branching 25-40 deg off the parent, down to generation 8 (~2.7 mm);
- 5 pulmonary arteries (root 20 mm, same rules), 6 pulmonary veins (two roots of 14 mm);
- 7 the tumour: a ball of 15-20 mm diameter placed deep in the lung (>= 45 mm under the
  skin) at least 4 mm clear of every airway and vessel;
- 8 mediastinum (heart and great vessels, an obstacle).

Voxels are 1 x 1 x 1.5 mm; the affine flips the first two index axes (the image is stored
left-to-right reversed, posterior-to-anterior reversed) and turns the grid by 4 deg about the
superior axis, so the phantom exercises the full voxel-to-world transform.

The scene: needle diameter 1 mm, clearance 1 mm, kappa_max 0.02 /mm; obstacles are the
labels in :data:`OBSTACLE_LABELS`; the insertion site lies on the skin midway between two ribs
and the target at the tumour centre. Among candidate sites on the skin, the one is chosen where
a single arc of curvature <= 0.01 /mm reaches the target with at least 1 mm to spare beyond the
tube while the straight line does not (so the plan must steer), falling back to a straight
line; the target direction is that arc's tangent at the target. The tissue parameters are
illustrative (of the order of the paper's gel fits), not measured lung values.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from needle_ompl.anatomy.distance_field import DistanceFieldWorld
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.geometry import arc_through, axis_angle, frame_from_direction

LABELS = {"body_wall": 1, "rib": 2, "lung": 3, "airway": 4, "artery": 5, "vein": 6, "tumour": 7,
          "mediastinum": 8}
OBSTACLES = ("rib", "airway", "artery", "vein", "mediastinum")
OBSTACLE_LABELS = tuple(LABELS[n] for n in OBSTACLES)
TISSUE = ({"labels": ["body_wall"], "mu_rot": 0.232, "mu_norot": 0.248, "f_c": 47.7},
          {"labels": ["lung"], "mu_rot": 0.15, "mu_norot": 0.16, "f_c": 20.0},
          {"labels": ["tumour"], "mu_rot": 0.30, "mu_norot": 0.32, "f_c": 80.0})
SPACING = (1.0, 1.0, 1.5)
BODY_AXES = (160.0, 110.0)
WALL = 15.0
LUNG_CENTRE = np.array([-85.0, 0.0, 0.0])
LUNG_AXES = np.array([62.0, 92.0, 115.0])
MEDIASTINUM_X = -25.0
RIB_PITCH, RIB_HALF_HEIGHT, RIB_DEPTH = 25.0, 5.5, (4.0, 12.0)
SHRINK, MAX_GENERATION = 0.79, 8
NEEDLE = {"kappa_max": 0.02, "diameter": 1.0, "clearance": 1.0, "max_length": 250.0}
IMAGE_NAME = "lung_phantom.nii.gz"
NAMES_FILE = "lung_phantom_labels.json"
"""The labels' names (:data:`LABELS`), so scenes, the viewer and tissue entries use them."""


def phantom_affine() -> np.ndarray:
    """Voxel-to-RAS affine: i -> -x, j -> -y, k -> +z, spacing 1 x 1 x 1.5, turned 4 deg."""
    turn = axis_angle(np.array([0.0, 0.0, 1.0]), math.radians(4.0))
    A = np.eye(4)
    A[:3, :3] = turn @ np.diag([-1.0, -1.0, 1.0]) @ np.diag(SPACING)
    A[:3, 3] = turn @ np.array([14.0, 128.0, -120.0])
    return A


SHAPE = (190, 256, 171)


def _ellipse_depth(x: np.ndarray, y: np.ndarray, a: float, b: float) -> np.ndarray:
    """Approximate signed distance (mm, negative inside) to the ellipse x^2/a^2 + y^2/b^2 = 1."""
    rho = np.sqrt((x / a) ** 2 + (y / b) ** 2)
    grad = np.sqrt((x / a**2) ** 2 + (y / b**2) ** 2) / np.maximum(rho, 1e-9)
    return (rho - 1.0) / np.maximum(grad, 1e-9)


def _lung(p: np.ndarray) -> np.ndarray:
    x, y = p[..., 0], p[..., 1]
    inside = np.sum(((p - LUNG_CENTRE) / LUNG_AXES) ** 2, axis=-1) <= 1.0
    return inside & (_ellipse_depth(x, y, *BODY_AXES) < -(WALL + 2.0)) & (x < MEDIASTINUM_X - 2.0)


def _background(affine: np.ndarray) -> np.ndarray:
    """Body wall, ribs, lung and mediastinum, slice by slice."""
    data = np.zeros(SHAPE, np.uint8)
    ii, jj = np.meshgrid(np.arange(SHAPE[0]), np.arange(SHAPE[1]), indexing="ij")
    for k in range(SHAPE[2]):
        idx = np.stack([ii, jj, np.full_like(ii, k)], axis=-1).reshape(-1, 3).astype(float)
        p = idx @ affine[:3, :3].T + affine[:3, 3]
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        depth = _ellipse_depth(x, y, *BODY_AXES)
        lab = np.where(depth < 0.0, LABELS["body_wall"], 0)
        interior = depth < -WALL
        lab[interior & (x >= MEDIASTINUM_X) & (np.abs(z) <= 110.0)] = LABELS["mediastinum"]
        lab[_lung(p)] = LABELS["lung"]
        rib_z = np.abs((z + 100.0 + RIB_PITCH / 2) % RIB_PITCH - RIB_PITCH / 2) <= RIB_HALF_HEIGHT
        ribs = (depth < -RIB_DEPTH[0]) & (depth > -RIB_DEPTH[1]) & rib_z & (np.abs(z) <= 110.0)
        lab[ribs] = LABELS["rib"]
        data[:, :, k] = lab.reshape(SHAPE[:2])
    return data


def _grow(rng: np.random.Generator, start: np.ndarray, direction: np.ndarray, diameter: float,
          generation: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Segments (p0, p1, radius) of one tree from a trunk of ``generation`` at ``start``:
    bifurcations whose children end inside the lung (module docstring)."""
    segs: list[tuple[np.ndarray, np.ndarray, float]] = []
    d = direction / np.linalg.norm(direction)
    stack = [(start, d, diameter, generation, rng.uniform(0.0, 2 * math.pi))]
    while stack:
        p, d, dia, gen, plane = stack.pop()
        end = p + d * 3.0 * dia * rng.uniform(0.8, 1.2)
        segs.append((p, end, dia / 2.0))
        if gen >= MAX_GENERATION:
            continue
        R = frame_from_direction(d)
        best: list[np.ndarray] = []
        for _ in range(8):  # try branching planes; keep the one with most children in the lung
            plane = plane + math.pi / 2 + rng.uniform(-0.4, 0.4)
            axis = R @ np.array([-math.sin(plane), math.cos(plane), 0.0])
            kids = [axis_angle(axis, sgn * math.radians(rng.uniform(25.0, 40.0))) @ d for sgn in (1, -1)]
            kept = [k for k in kids if _lung((end + k * 3.0 * dia * SHRINK)[None, :])[0]]
            if len(kept) > len(best):
                best = kept
            if len(best) == 2:
                break
        stack.extend((end, k, dia * SHRINK, gen + 1, plane) for k in best)
    return segs


def _paint(data: np.ndarray, affine: np.ndarray, segs, label: int) -> None:
    """Label every voxel within a segment's radius (tubes with round ends)."""
    inv = np.linalg.inv(affine)
    for p0, p1, r in segs:
        box = np.array([np.minimum(p0, p1) - r, np.maximum(p0, p1) + r])
        corners = np.array([[box[a][0], box[b][1], box[c][2]]
                            for a in (0, 1) for b in (0, 1) for c in (0, 1)])
        ic = corners @ inv[:3, :3].T + inv[:3, 3]
        lo = np.clip(np.floor(ic.min(axis=0)).astype(int), 0, np.array(SHAPE) - 1)
        hi = np.clip(np.ceil(ic.max(axis=0)).astype(int) + 1, 0, np.array(SHAPE))
        if np.any(hi <= lo):
            continue
        grid = np.stack(np.meshgrid(*[np.arange(lo[a], hi[a]) for a in range(3)], indexing="ij"), axis=-1)
        q = grid.reshape(-1, 3) @ affine[:3, :3].T + affine[:3, 3]
        v = p1 - p0
        t = np.clip((q - p0) @ v / max(float(v @ v), 1e-12), 0.0, 1.0)
        hit = np.linalg.norm(q - (p0 + t[:, None] * v), axis=1) <= r
        sub = data[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        flat = sub.reshape(-1)
        flat[hit & (flat != 0)] = label
        sub[...] = flat.reshape(sub.shape)


def lung_phantom(seed: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(labels (I, J, K) uint8, affine, scene dict without the image path) for ``seed``."""
    rng = np.random.default_rng(seed)
    affine = phantom_affine()
    data = _background(affine)
    carina = np.array([0.0, 10.0, 135.0 - 3.0 * 18.0])
    trees = {
        "airway": [[(np.array([0.0, 10.0, 140.0]), carina, 9.0)],  # the trachea
                   _grow(rng, carina, np.array([-0.8, 0.0, -0.6]), 18.0 * SHRINK, 1)],
        "artery": [_grow(rng, np.array([-10.0, 30.0, 55.0]), np.array([-1.0, 0.2, 0.5]), 15.8, 1),
                   _grow(rng, np.array([-10.0, 30.0, 55.0]), np.array([-1.0, 0.1, -0.6]), 15.8, 1)],
        "vein": [_grow(rng, np.array([-10.0, -15.0, 30.0]), np.array([-1.0, -0.1, 0.3]), 14.0, 1),
                 _grow(rng, np.array([-10.0, -15.0, -5.0]), np.array([-1.0, -0.2, -0.5]), 14.0, 1)],
    }
    for name, roots in trees.items():
        for segs in roots:
            _paint(data, affine, segs, LABELS[name])
    world = DistanceFieldWorld.from_mask(np.isin(data, OBSTACLE_LABELS), affine)
    tumour_r = rng.uniform(7.5, 10.0)
    lo, hi = LUNG_CENTRE - LUNG_AXES, LUNG_CENTRE + LUNG_AXES
    for _ in range(20000):
        c = rng.uniform(lo, hi)
        if (_lung(c[None, :])[0] and -_ellipse_depth(c[0:1], c[1:2], *BODY_AXES)[0] >= 45.0
                and world.clearance(c[None, :])[0] >= tumour_r + 4.0):
            break
    else:
        raise RuntimeError(f"seed {seed}: no place for the tumour")
    _paint(data, affine, [(c, c, tumour_r)], LABELS["tumour"])
    insertion, direction = _insertion(rng, world, c)
    low = np.maximum(np.minimum(insertion, c) - 40.0, world_box(affine)[0])
    high = np.minimum(np.maximum(insertion, c) + 40.0, world_box(affine)[1])
    scene = {
        "format": "needle-ompl/scene", "version": 1, "name": f"lung-phantom-{seed}",
        "description": f"procedural left-lung phantom, seed {seed} (scenes/lung_phantom.py)",
        "needle": dict(NEEDLE),
        "insertion": {"position": [round(float(v), 4) for v in insertion], "tolerance": 0.5},
        "target": {"position": [round(float(v), 4) for v in c],
                   "direction": [round(float(v), 6) for v in direction]},
        "obstacles": [{"type": "segmentation", "image": IMAGE_NAME, "labels": list(OBSTACLES),
                       "label_names": NAMES_FILE, "representation": "distance_field"}],
        "tissue": [dict(t) for t in TISSUE],
        "force_model": "shear-double",
        "bounds": {"low": [round(float(v), 3) for v in low], "high": [round(float(v), 3) for v in high]},
    }
    return data, affine, scene


def world_box(affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World box of the voxel centres."""
    corners = np.array([[i, j, k] for i in (0, SHAPE[0] - 1) for j in (0, SHAPE[1] - 1)
                        for k in (0, SHAPE[2] - 1)], float)
    w = corners @ affine[:3, :3].T + affine[:3, 3]
    return w.min(axis=0), w.max(axis=0)


def _insertion(rng: np.random.Generator, world: DistanceFieldWorld, target: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """A skin point between two ribs and the target direction (module docstring)."""
    tube = NEEDLE["diameter"] / 2.0 + NEEDLE["clearance"] + 1.0
    a, b = BODY_AXES
    rib_mid = -100.0 + RIB_PITCH / 2.0 + RIB_PITCH * np.arange(9)
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for z in rib_mid[np.abs(rib_mid - target[2]) <= 60.0]:
        for ang in np.linspace(math.radians(100.0), math.radians(260.0), 33):
            p = np.array([a * math.cos(ang), b * math.sin(ang), z])
            dist = float(np.linalg.norm(target - p))
            if dist > 160.0:
                continue
            straight = _arc_ok(world, p, target, 0.0, 0.0, tube)
            for kappa in (0.005, 0.0075, 0.01):
                for psi in rng.uniform(0.0, 2 * math.pi, 6):
                    if _arc_ok(world, p, target, kappa, psi, tube):
                        score = dist + (0.0 if not straight else 1000.0)
                        if best is None or score < best[0]:
                            best = (score, p, arc_through(p, target, kappa, psi)[1])
            if straight and (best is None or dist + 2000.0 < best[0]):
                best = (dist + 2000.0, p, (target - p) / dist)
    if best is None:
        raise RuntimeError("no insertion site reaches the tumour")
    return best[1], best[2]


def _arc_ok(world: DistanceFieldWorld, p: np.ndarray, target: np.ndarray, kappa: float, psi: float,
            tube: float) -> bool:
    R0, _, length = arc_through(p, target, kappa, psi)
    return world.arc_free(p, R0, kappa, 0.0, length, tube)


def write_phantom(seed: int, out_dir: str | Path) -> Path:
    """Write ``lung_phantom.nii.gz``, its label names and ``scene.yaml`` into ``out_dir``; the
    scene path."""
    out_dir = Path(out_dir)
    data, affine, scene = lung_phantom(seed)
    (out_dir / NAMES_FILE).write_text(json.dumps({str(v): k for k, v in LABELS.items()}, indent=1) + "\n")
    image = out_dir / IMAGE_NAME
    tmp = out_dir / f".{IMAGE_NAME}.tmp.nii.gz"
    write_nifti(tmp, data, affine)
    tmp.replace(image)
    path = out_dir / "scene.yaml"
    tmp_scene = out_dir / ".scene.yaml.tmp"
    tmp_scene.write_text(yaml.safe_dump(scene, sort_keys=False, default_flow_style=None))
    tmp_scene.replace(path)
    return path
