"""Closest approaches of a plan to each obstacle, against brute force: dense centreline samples
against sphere formulas and against every voxel centre of a structure, a voxel field built by
an independent transform, and the plan command's file and summary line."""

from __future__ import annotations

import json
import subprocess

import clirun
import nibabel as nib
import numpy as np
import pytest

from needle_ompl.anatomy import field_cache
from needle_ompl.anatomy.closest import RANGE, structure_distances
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.anatomy.obstacle import SegmentationObstacle
from needle_ompl.driver import planning
from needle_ompl.export.centreline import read as read_export
from needle_ompl.path import from_dict, load
from needle_ompl.scene import load as load_scene
from needle_ompl.scenes.random_spheres import random_spheres_scene
from needle_ompl.world.closest import closest_approaches, describe


def cli(*args) -> subprocess.CompletedProcess:
    return clirun.run(*args)


def nearest(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """min_j |points_i - targets_j| for every point (brute force, in chunks of ~1e6 pairs)."""
    out = np.empty(len(points))
    chunk = max(1, 1_000_000 // max(len(targets), 1))
    for a in range(0, len(points), chunk):
        d = np.linalg.norm(points[a:a + chunk, None, :] - targets[None, :, :], axis=2)
        out[a:a + chunk] = d.min(axis=1)
    return out


def label_values(folder) -> dict[str, int]:
    """Structure name -> label value of the phantom's names file."""
    names = json.loads((folder / "lung_phantom_labels.json").read_text())
    return {v: int(k) for k, v in names.items()}


@pytest.mark.parametrize("seed", [0, 5])
def test_sphere_distances_are_the_minimum_over_a_dense_centreline(seed):
    scene = random_spheres_scene(seed)
    result = planning.plan(scene, "force", "rgrrt", 0.5, 0)
    assert result.solved
    found = closest_approaches(result.path, scene.obstacles)
    assert sorted(a.obstacle for a in found) == sorted(f"sphere {i}" for i in range(len(scene.obstacles)))
    assert [a.distance for a in found] == sorted(a.distance for a in found)
    dense = result.path.sample(0.01)
    for a in found:
        ob = scene.obstacles[int(a.obstacle.split()[1])]
        d = np.linalg.norm(dense.points - ob.center, axis=1) - ob.radius
        k = int(np.argmin(d))
        assert abs(a.distance - d[k]) <= 0.01, a
        assert abs(a.depth - dense.s[k]) <= 0.05, (a, dense.s[k])
        assert np.linalg.norm(a.point - dense.points[np.argmin(np.abs(dense.s - a.depth))]) <= 0.01
        assert np.linalg.norm(a.point - ob.center) - ob.radius == pytest.approx(a.distance, abs=1e-9)
    assert found[0].distance > scene.needle.tube_radius  # the plan keeps its clearance


@pytest.fixture(scope="module")
def phantom_plan(tmp_path_factory):
    """The seed-0 lung phantom written by the CLI, and a plan of it by ``plan --out``."""
    folder = tmp_path_factory.mktemp("phantom")
    r = cli("scene", "lung-phantom", "--seed", 0, "--out", folder)
    assert r.returncode == 0, r.stderr
    out = folder / "plan.json"
    r = cli("plan", folder / "scene.yaml", "--iterations", 20_000, "--out", out)
    assert r.returncode == 0, r.stderr
    return folder, json.loads(out.read_text()), r.stdout


@pytest.mark.slow
def test_plan_command_writes_and_prints_the_closest_approaches(phantom_plan):
    folder, plan, stdout = phantom_plan
    scene = load_scene(folder / "scene.yaml")
    entries = plan["closest"]
    assert [e["obstacle"] for e in entries if e["distance"] is None] != [e["obstacle"] for e in entries]
    assert sorted(e["obstacle"] for e in entries) == sorted(s.name for s in scene.obstacles[0].structures)
    for e in entries:
        assert set(e) == {"obstacle", "distance", "depth", "point"}
        if e["distance"] is not None:
            assert 0 <= e["depth"] <= plan["length"] and len(e["point"]) == 3
    known = [e["distance"] for e in entries if e["distance"] is not None]
    assert known == sorted(known) and all(e["distance"] is None for e in entries[len(known):])
    line = stdout.strip().splitlines()[-1]
    assert line.startswith("solved ") and line.endswith(f"; closest: {describe(entries)}")
    near = [e for e in entries if e["distance"] is not None][:3]
    assert describe(entries) == ", ".join(
        f"{e['obstacle']} {e['distance']:.1f} mm at {e['depth']:.0f} mm" for e in near)
    # every reader of plan files still takes it
    assert load(folder / "plan.json").n_segments == len(plan["segments"])
    assert read_export(folder / "plan.json").length == pytest.approx(plan["length"])


@pytest.mark.slow
def test_structure_distances_are_the_minimum_over_every_voxel_centre(phantom_plan):
    folder, plan, _ = phantom_plan
    names = label_values(folder)
    img = nib.load(str(folder / "lung_phantom.nii.gz"))
    data, A = np.asarray(img.dataobj), img.affine
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    c = min(spacing.max() / 2, 0.9 * spacing.min())
    half_diagonal = np.linalg.norm(spacing) / 2
    path = from_dict(plan, "plan")
    dense = path.sample(0.05).points
    for e in plan["closest"]:
        centres = np.argwhere(data == names[e["obstacle"]]) @ A[:3, :3].T + A[:3, 3]
        near = centres[np.all(np.abs(centres - dense.mean(axis=0)) <= np.ptp(dense, axis=0) / 2 + RANGE + 5,
                              axis=1)]
        brute = nearest(dense, near).min() if len(near) else np.inf
        if e["distance"] is None:
            assert brute - c > RANGE, e
            continue
        assert abs(e["distance"] - brute) <= half_diagonal, (e, brute)
        assert e["distance"] == pytest.approx(brute - c, abs=0.03), (e, brute)  # the field's surface
        assert nearest(np.array([e["point"]]), near)[0] - c == pytest.approx(e["distance"], abs=2e-3)
        assert nearest(np.array([e["point"]]), dense)[0] <= 0.03  # on the centreline


def test_signed_distance_inside_and_outside_a_structure(phantom_plan):
    """Around the vein, inside and out: the nearest vein voxel centre (outside) or non-vein
    voxel centre (inside), minus c; inside is where the nearest voxel is a vein voxel."""
    folder, _, _ = phantom_plan
    scene = load_scene(folder / "scene.yaml")
    ob = scene.obstacles[0]
    value = label_values(folder)["vein"]
    img = nib.load(str(folder / "lung_phantom.nii.gz"))
    data, A = np.asarray(img.dataobj), img.affine
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    c = min(spacing.max() / 2, 0.9 * spacing.min())
    vein = np.argwhere(data == value)
    rng = np.random.default_rng(1)
    local = vein[np.abs(vein - vein[len(vein) // 2]).max(axis=1) <= 6]  # one stretch of the vein
    pick = local[rng.choice(len(local), 300)]
    pts = (pick + rng.uniform(-2.5, 2.5, pick.shape)) @ A[:3, :3].T + A[:3, 3]
    before = dict(field_cache.COUNTS)
    fn = dict((s.name, f) for s, f in structure_distances(ob, pts))["vein"]
    assert field_cache.COUNTS["built"] == before["built"]  # the plan command stored the shells
    got = fn(pts)
    inv = np.linalg.inv(A)
    idx = np.rint(pts @ inv[:3, :3].T + inv[:3, 3]).astype(int)
    inside = data[idx[:, 0], idx[:, 1], idx[:, 2]] == value
    assert 50 < inside.sum() < 250
    lo, hi = idx.min(axis=0) - 8, idx.max(axis=0) + 9
    box = np.argwhere(np.ones(hi - lo, bool)) + lo
    box = box[np.all((box >= 0) & (box < data.shape), axis=1)]
    other = box[data[box[:, 0], box[:, 1], box[:, 2]] != value] @ A[:3, :3].T + A[:3, 3]
    want = np.where(inside, -(nearest(pts, other) - c), nearest(pts, vein @ A[:3, :3].T + A[:3, 3]) - c)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_thick_slices_agree_with_the_distance_field_at_its_grid_points(tmp_path):
    """On a 1 x 1 x 3 mm grid the field lives on 1-mm sub-voxels (anatomy.refine); at their
    centres it is the EDT distance minus c, which the per-structure distance must equal (one
    structure: inside too; two: their minimum outside both)."""
    shape = (36, 32, 12)
    A = np.diag([1.0, 1.0, 3.0, 1.0])
    A[:3, 3] = [-10.0, 4.0, 20.0]
    ijk = np.indices(shape).reshape(3, -1).T
    xyz = ijk @ A[:3, :3].T + A[:3, 3]
    lab = np.zeros(len(ijk), np.uint8)
    lab[np.linalg.norm(xyz - [0.0, 18.0, 36.0], axis=1) <= 7.5] = 1
    lab[(np.abs(xyz[:, 0] - 17.0) <= 2.0) & (xyz[:, 2] <= 38.0)] = 2  # a wall 5 voxels thick
    write_nifti(tmp_path / "labels.nii.gz", lab.reshape(shape), A)
    image = tmp_path / "labels.nii.gz"
    for labels in ([1], [1, 2]):
        ob = SegmentationObstacle("labels.nii.gz", image, labels, cache_dir=tmp_path)
        v = ob.volumes()
        assert v["sdf"].shape == (36, 32, 36)  # refined 3x along the thick axis
        F = v["sdf_affine"]
        grid = np.indices(v["sdf"].shape).reshape(3, -1).T @ F[:3, :3].T + F[:3, 3]
        field = np.asarray(v["sdf"], float).ravel()
        mine = np.min([f(grid) for _, f in structure_distances(ob, grid)], axis=0)
        check = np.abs(field) < RANGE if len(labels) == 1 else (field > 0) & (field < RANGE)
        assert check.sum() > 10_000
        np.testing.assert_allclose(mine[check], field[check], atol=1e-4)


def test_no_obstacles_and_far_structures_read_plainly():
    assert describe([]) == "no obstacles"
    assert describe([{"obstacle": "rib", "distance": None, "depth": None, "point": None}]) \
        == f"nothing within {RANGE:g} mm"
    entries = [{"obstacle": "vein", "distance": 7.94, "depth": 12.2, "point": [0, 0, 0]},
               {"obstacle": "aorta", "distance": 4.12, "depth": 63.5, "point": [0, 0, 0]}]
    assert describe(entries, 1) == "aorta 4.1 mm at 64 mm"
    straight = from_dict({"segments": [{"length": 10.0, "curvature": 0.0}]}, "p")
    assert closest_approaches(straight, []) == []
