"""Entry anywhere on the skin, against independent computations: the body's voxel boundary,
normals from scipy's Euclidean distance transform, the body mask along the shaft, analytic
ray exits; a TotalSegmentator-style folder (a body mask beside the organs), the lung phantom."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import clirun
import nibabel as nib
import numpy as np
import pytest
import yaml
from scipy import ndimage

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.body import depth_field
from needle_ompl.anatomy.distance_field import DistanceFieldWorld

SPACING = np.array([1.5, 1.5, 2.5])
SHAPE = (120, 100, 64)
ORIGIN = np.array([-90.0, -75.0, -80.0])
TARGET = np.array([-20.0, 5.0, 0.0])
MAX_ANGLE = 0.35


def cli(*argv, cwd=None) -> subprocess.CompletedProcess:
    return clirun.run(*argv, cwd=cwd)


def affine() -> np.ndarray:
    A = np.diag([*SPACING, 1.0])
    A[:3, 3] = ORIGIN
    return A


def centres() -> np.ndarray:
    idx = np.indices(SHAPE).reshape(3, -1).T
    return (idx * SPACING + ORIGIN).reshape(*SHAPE, 3)


def masks() -> dict[str, np.ndarray]:
    """A chest-like body (elliptic cylinder cut by the image's top and bottom), a lung, a rib
    bar just under the skin and an aorta."""
    x = centres()
    body = (x[..., 0] / 80.0) ** 2 + (x[..., 1] / 60.0) ** 2 <= 1.0
    lung = ((x[..., 0] + 25.0) / 35.0) ** 2 + ((x[..., 1] - 5.0) / 30.0) ** 2 + (x[..., 2] / 60.0) ** 2 <= 1.0
    shell = (x[..., 0] / 74.0) ** 2 + (x[..., 1] / 54.0) ** 2 >= 1.0
    rib = (np.abs(x[..., 2] - 20.0) <= 4.0) & shell & body
    aorta = (x[..., 0] - 20.0) ** 2 + (x[..., 1] + 10.0) ** 2 <= 10.0 ** 2
    return {"body": body, "lung_left": lung & ~rib, "rib_left_1": rib, "aorta": aorta & ~lung}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("totalseg") / "segmentations"
    out.mkdir()
    for name, m in masks().items():
        nib.save(nib.Nifti1Image(m.astype(np.uint8), affine()), str(out / f"{name}.nii.gz"))
    return out


@pytest.fixture(scope="module")
def planned(folder, tmp_path_factory) -> tuple[Path, list[dict]]:
    work = tmp_path_factory.mktemp("skin")
    scene = work / "skin.yaml"
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--target-direction", "1,0,1", "--entry", "skin",
            "--entry-max-angle", MAX_ANGLE, "--out", scene)
    assert r.returncode == 0, r.stderr
    r = cli("plan", scene, "--time", "1", "--alternatives", "3", "--alternatives-spacing", "25",
            "--out", work / "plan.json")
    assert r.returncode == 0, r.stderr
    plans = [json.loads((work / name).read_text()) for name in ("plan.json", "plan.2.json", "plan.3.json")]
    return scene, plans


@pytest.mark.slow
def test_the_scene_takes_the_body_mask_and_excludes_the_ribs(planned):
    scene_file, _ = planned
    obj = yaml.safe_load(scene_file.read_text())
    assert obj["insertion"]["region"] == "skin"
    assert obj["insertion"]["body"]["structure"] == "body"
    assert obj["obstacles"][0]["labels"] == ["aorta", "rib_left_1"]
    scene = scene_mod.load(scene_file)
    assert scene.skin is not None


def _boundary_faces(body: np.ndarray) -> np.ndarray:
    """World midpoints of the faces between a body voxel and an outside voxel."""
    out = []
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        change = body[tuple(lo)] != body[tuple(hi)]
        idx = np.argwhere(change).astype(float)
        idx[:, a] += 0.5
        out.append(idx * SPACING + ORIGIN)
    return np.vstack(out)


def test_every_entry_lies_on_the_body_surface_within_the_angle_and_the_shaft_stays_inside(planned):
    _, plans = planned
    body = masks()["body"]
    faces = _boundary_faces(body)
    # normals from an independent signed distance: scipy's EDT on the voxel grid, its gradient
    inside = ndimage.distance_transform_edt(body, sampling=SPACING)
    outside = ndimage.distance_transform_edt(~body, sampling=SPACING)
    gx, gy, gz = np.gradient(inside - outside, *SPACING)
    to_body = ndimage.distance_transform_edt(~body, sampling=SPACING)  # mm to the nearest body voxel
    for plan in plans:
        assert plan["solved"]
        entry = np.array(plan["entry"]["point"])
        points = np.array(plan["points"])
        assert np.allclose(points[0], entry, atol=1e-6)
        # on the surface: within one voxel of the voxel boundary
        assert np.min(np.linalg.norm(faces - entry, axis=1)) <= SPACING.max()
        # the angle to the normal of the independent field (its gradient interpolated at the
        # entry) is within the limit, to the difference of the two discrete gradients
        at = ((entry - ORIGIN) / SPACING)[:, None]
        n = np.array([ndimage.map_coordinates(g, at, order=1)[0] for g in (gx, gy, gz)])
        z = points[1] - points[0]
        angle = math.acos(float(n @ z) / (np.linalg.norm(n) * np.linalg.norm(z)))
        assert plan["entry"]["angle"] <= MAX_ANGLE + 1e-9
        assert angle <= MAX_ANGLE + 0.1
        # after the entry no point of the shaft lies outside the body (to half a voxel)
        idx = np.clip(np.rint((points[1:] - ORIGIN) / SPACING).astype(int), 0, np.array(SHAPE) - 1)
        assert np.all(to_body[idx[:, 0], idx[:, 1], idx[:, 2]] <= SPACING.max() / 2 + 1e-9)


def test_alternatives_are_ranked_and_at_least_the_spacing_apart(planned):
    _, plans = planned
    costs = [p["max_force"] for p in plans]
    assert costs == sorted(costs) and costs[0] > 0.0  # the arrival direction makes them bend
    entries = np.array([p["entry"]["point"] for p in plans])
    for a in range(3):
        for b in range(a + 1, 3):
            assert np.linalg.norm(entries[a] - entries[b]) >= 25.0


def test_ray_exit_matches_a_dense_march_and_a_ball():
    """A ball of radius 30 mm on 1 mm voxels: exits from its centre lie at its surface (the
    voxel faces, within one voxel), and equal a dense march of the same field to 1e-3 mm."""
    idx = np.indices((81, 81, 81)).reshape(3, -1).T - 40.0
    ball = (np.linalg.norm(idx, axis=1) <= 30.0).reshape(81, 81, 81)
    A = np.eye(4)
    A[:3, 3] = -40.0
    depth = depth_field(ball, A, "ball")
    rng = np.random.default_rng(0)
    for _ in range(10):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        p = rng.uniform(-10.0, 10.0, 3)
        t = depth.ray_exit(p, d, 200.0)
        ts = np.arange(0.0, 100.0, 1e-3)
        v = depth.clearance(p + ts[:, None] * d)
        first = ts[np.argmax(v <= 0.0)]
        assert t == pytest.approx(first, abs=2e-3)
        assert abs(np.linalg.norm(p + t * d) - 30.5) <= 1.0
    assert depth.ray_exit(np.array([0.0, 0.0, 60.0]), np.array([0.0, 0.0, 1.0]), 200.0) == -1.0


def test_the_depth_field_is_positive_inside_and_zero_on_the_voxel_faces():
    body = np.zeros((20, 20, 20), bool)
    body[5:15, 5:15, 5:15] = True
    depth = depth_field(body, np.eye(4), "cube")
    assert isinstance(depth, DistanceFieldWorld)
    assert depth.clearance(np.array([[9.5, 9.5, 9.5]]))[0] > 4.0
    # the face between voxel 14 (inside) and 15 (outside) lies at index 14.5
    assert abs(depth.clearance(np.array([[14.5, 9.5, 9.5]]))[0]) < 0.05


def test_the_target_direction_is_free_by_default(folder, tmp_path):
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--entry", "skin", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "direction" not in yaml.safe_load(out.read_text())["target"]
    assert scene_mod.load(out).target_direction is None


@pytest.mark.slow
def test_with_a_free_arrival_the_force_planner_takes_the_shortest_straight_needle(folder, tmp_path):
    """Every straight needle costs 0: ties go to the shorter plan, so the plan approaches the
    shortest admissible straight line, the distance from the target to the body's boundary
    (brute force over the voxel faces)."""
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--entry", "skin", "--out", out)
    assert r.returncode == 0, r.stderr
    r = cli("plan", out, "--time", "1", "--out", tmp_path / "p.json")
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    nearest = float(np.min(np.linalg.norm(_boundary_faces(masks()["body"]) - TARGET, axis=1)))
    assert plan["max_force"] == pytest.approx(0.0, abs=1e-9)
    assert nearest - SPACING.max() <= plan["length"] <= nearest + 3.0
    zero = [e["length"] for e in plan["trace"] if e["max_force"] <= 1e-9]
    assert len(zero) > 1 and plan["length"] == pytest.approx(min(zero))  # the shortest tie won


@pytest.mark.slow
def test_the_phantom_plans_from_the_skin(tmp_path):
    phantom = Path(__file__).resolve().parents[1] / "scenes" / "lung_phantom"
    scene = tmp_path / "skin.yaml"
    obj = yaml.safe_load((phantom / "scene.yaml").read_text())
    target = ",".join(str(v) for v in obj["target"]["position"])
    r = cli("scene", "from-segmentation", phantom / "lung_phantom.nii.gz", "--label-names",
            phantom / "lung_phantom_labels.json", "--obstacle-labels", "airway,artery,vein,mediastinum",
            "--target", target, "--entry", "skin", "--out", scene)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(scene.read_text())
    assert "rib" in obj["obstacles"][0]["labels"]
    body = obj["insertion"]["body"]
    assert body["structures"] == "all"
    assert (tmp_path / body["image"]).resolve() == (phantom / "lung_phantom.nii.gz").resolve()
    r = cli("plan", scene, "--time", "1", "--out", tmp_path / "p.json")
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    assert plan["entry"]["angle"] <= 0.35 + 1e-9
    assert "entry (" in r.stdout


@pytest.mark.parametrize("extra, words", [
    (["--entry-within", "30"], ["--entry-within", "--insertion"]),
    (["--ct", "missing.nrrd"], ["--ct", "missing.nrrd"]),
    (["--entry-max-angle", "2"], ["--entry-max-angle"]),
    (["--entry-structure", "skin"], ["--entry-structure", "skin"]),
])
def test_bad_skin_options_exit_2_with_one_line_and_write_nothing(folder, tmp_path, extra, words):
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--entry", "skin", *extra, "--out", out)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and all(w in lines[0] for w in words), r.stderr
    assert not out.exists()


def test_a_target_outside_the_body_is_refused(folder, tmp_path):
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target", "0,-70,0",
            "--entry", "skin", "--out", out)
    assert r.returncode == 2 and "outside the body" in r.stderr and not out.exists()


def test_alternatives_need_a_skin_scene(tmp_path):
    default = Path(__file__).resolve().parents[1] / "scenes" / "default.yaml"
    r = cli("plan", default, "--time", "0.2", "--alternatives", "2", "--out", tmp_path / "p.json")
    assert r.returncode == 2 and "--alternatives" in r.stderr
    assert not (tmp_path / "p.json").exists()


@pytest.mark.slow
def test_a_target_cone_bounds_the_arrival_direction(folder, tmp_path):
    """--target-direction with --target-max-angle: the plan's last tangent lies within the cone
    (its points, independently), and a cone wide enough admits the straight needle."""
    out = tmp_path / "s.yaml"
    axis = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--target-direction", "1,0,1", "--target-max-angle", "0.3",
            "--entry", "skin", "--out", out)
    assert r.returncode == 0, r.stderr
    assert yaml.safe_load(out.read_text())["target"]["max_angle"] == 0.3
    r = cli("plan", out, "--time", "1", "--out", tmp_path / "p.json")
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    points = np.array(plan["points"])
    tangent = points[-1] - points[-2]
    angle = math.acos(float(tangent @ axis) / np.linalg.norm(tangent))
    assert angle <= 0.3 + 0.01  # the last 0.5 mm chord of an arc of kappa <= 0.02/mm
    bent = json.loads((tmp_path / "p.json").read_text())["max_force"]
    r = cli("scene", "from-segmentation", folder, "--obstacle-labels", "aorta", "--target",
            ",".join(map(str, TARGET)), "--target-direction", "1,0,1", "--target-max-angle", "3.1",
            "--entry", "skin", "--out", tmp_path / "wide.yaml")
    assert r.returncode == 0, r.stderr
    r = cli("plan", tmp_path / "wide.yaml", "--time", "1", "--out", tmp_path / "w.json")
    assert r.returncode == 0, r.stderr
    wide = json.loads((tmp_path / "w.json").read_text())["max_force"]
    assert wide == pytest.approx(0.0, abs=1e-9) and bent > 0.0


def test_a_fine_body_is_coarsened_and_keeps_its_surface():
    """A ball of radius 20 mm on 0.5 mm voxels becomes 1.5 mm blocks whose depth field's zero
    level stays within half a block of the analytic sphere, and whose centres map right."""
    from needle_ompl.anatomy.body import coarsen

    n = 100
    idx = np.indices((n, n, n)).reshape(3, -1).T * 0.5 - 25.0
    fine = (np.linalg.norm(idx, axis=1) <= 20.0).reshape(n, n, n)
    A = np.diag([0.5, 0.5, 0.5, 1.0])
    A[:3, 3] = -25.0
    mask, B = coarsen(fine, A)
    assert mask.shape == (34, 34, 34) and np.allclose(np.linalg.norm(B[:3, :3], axis=0), 1.5)
    assert np.allclose(B[:3, 3], -25.0 + 0.5)  # the first block's centre: its voxels' mean
    depth = depth_field(mask, B, "ball")
    rng = np.random.default_rng(1)
    for _ in range(20):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = depth.ray_exit(np.zeros(3), d, 100.0)
        assert abs(t - 20.0) <= 0.75 + 0.25  # half a block, and the field's own face offset
