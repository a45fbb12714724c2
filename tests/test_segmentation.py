"""Segmentation import: world frame of NIfTI and NRRD, distance field and fcl mesh against
analytic spheres, plans in a segmentation, bad inputs, the tissue lookup."""

from __future__ import annotations

from pathlib import Path

import clirun
import nibabel as nib
import numpy as np
import pytest
import yaml

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy import label_map as seg
from needle_ompl.anatomy.distance_field import DistanceFieldWorld
from needle_ompl.anatomy.mesh_world import MeshWorld
from needle_ompl.anatomy.obstacle import SegmentationObstacle, _balls_inside
from needle_ompl.anatomy.surface import surface_mesh
from needle_ompl.anatomy.tissue import tissue_lookup
from needle_ompl.driver import planning
from needle_ompl.errors import InputError
from needle_ompl.geometry import arc_points, frame_from_direction
from needle_ompl.world.collision import SphereWorld, world_for

SPACING = np.array([1.0, 0.8, 1.5])
SHAPE = (70, 150, 50)
CENTRES = np.array([[2.0, -2.0, -70.0], [-12.0, 8.0, -95.0], [14.0, -12.0, -48.0]])
RADII = np.array([8.0, 6.0, 5.0])
INSERTION = np.array([0.0, 0.0, -122.0])
TARGET = np.array([3.0, 1.0, -22.0])
HALF_VOXEL = 0.5 * SPACING.max()


def sphere_affine() -> np.ndarray:
    """i -> -x, j -> +z, k -> -y (det < 0), spacing 1 x 0.8 x 1.5, turned 10 deg, offset."""
    th = np.radians(10.0)
    turn = np.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
    flip = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    A = np.eye(4)
    A[:3, :3] = turn @ flip @ np.diag(SPACING)
    A[:3, 3] = [36.0, 38.0, -130.0]
    return A


def analytic(points: np.ndarray) -> np.ndarray:
    return (np.linalg.norm(points[:, None, :] - CENTRES[None], axis=2) - RADII).min(axis=1)


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> dict[str, Path]:
    """The spheres (labels 1, 2, 3 in tissue label 4) as NIfTI, LPS NRRD and RAS NRRD."""
    d = tmp_path_factory.mktemp("seg")
    A = sphere_affine()
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), -1).reshape(-1, 3)
    world = idx @ A[:3, :3].T + A[:3, 3]
    lab = np.full(len(world), 4, np.uint8)
    for k in range(3):
        lab[np.linalg.norm(world - CENTRES[k], axis=1) <= RADII[k]] = k + 1
    lab = lab.reshape(SHAPE)
    out = {"nii": d / "spheres.nii.gz", "lps": d / "spheres.nrrd", "ras": d / "spheres_ras.nrrd"}
    seg.write_nifti(out["nii"], lab, A)
    seg.write_nrrd(out["lps"], lab, A)
    seg.write_nrrd(out["ras"], lab, A, "right-anterior-superior")
    from needle_ompl.anatomy.dicom_series import write_dicom_series

    write_dicom_series(d / "spheres_dicom", lab, A)
    out["dicom"] = d / "spheres_dicom"
    return out


@pytest.mark.slow
def test_nifti_and_nrrd_import_to_the_same_world_positions(images):
    maps = {k: seg.read_label_map(p) for k, p in images.items()}
    import nrrd

    assert nrrd.read_header(str(images["lps"]))["space"] == "left-posterior-superior"
    ref = maps["nii"]
    idx = np.argwhere(np.ones(ref.data.shape, bool))
    centres = idx @ ref.affine[:3, :3].T + ref.affine[:3, 3]
    for lm in maps.values():
        # every voxel centre of the NIfTI holds the same label in every import
        assert np.array_equal(lm.labels_at(centres), ref.data.reshape(-1))
        if lm is not maps["dicom"]:  # DICOM orders slices along its normal, so may flip k
            assert np.array_equal(lm.data, ref.data)
            assert np.allclose(lm.affine, sphere_affine(), atol=1e-4)
        for k in range(3):
            vox = np.argwhere(lm.data == k + 1)
            centroid = (vox @ lm.affine[:3, :3].T + lm.affine[:3, 3]).mean(axis=0)
            assert np.linalg.norm(centroid - CENTRES[k]) <= HALF_VOXEL
        assert list(lm.labels_at(CENTRES)) == [1, 2, 3]
        assert lm.labels_at(np.array([[500.0, 0.0, 0.0]]))[0] == -1


@pytest.mark.parametrize("kind", ["nii", "lps", "ras"])
def test_distance_field_and_mesh_agree_with_analytic_spheres(images, kind):
    lm = seg.read_label_map(images[kind])
    mask = np.isin(lm.data, [1, 2, 3])
    rng = np.random.default_rng(1)
    low, high = lm.bounds()
    pts = rng.uniform(low, high, (4000, 3))
    ana = analytic(pts)
    near = np.abs(ana) < 12.0
    df = DistanceFieldWorld.from_mask(mask, lm.affine)
    d_df = df.clearance(pts)
    assert np.abs(d_df - ana)[near].max() <= SPACING.max()
    assert (d_df - ana)[near & (ana > 0)].max() <= HALF_VOXEL  # never much optimistic outside
    verts, faces = surface_mesh(mask, lm.affine)
    dev = np.abs(np.linalg.norm(verts[:, None] - CENTRES[None], axis=2) - RADII).min(axis=1)
    assert dev.max() <= np.linalg.norm(SPACING) / 2
    import trimesh

    mesh = trimesh.Trimesh(verts, faces)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.volume == pytest.approx((4 / 3 * np.pi * RADII**3).sum(), rel=0.05)
    tri_centres = mesh.triangles_center
    owner = np.argmin(np.linalg.norm(tri_centres[:, None] - CENTRES[None], axis=2), axis=1)
    assert np.mean(np.sum(mesh.face_normals * (tri_centres - CENTRES[owner]), axis=1) > 0) > 0.99
    ob = SegmentationObstacle("x", images[kind], [1, 2, 3])
    mw = MeshWorld(verts, faces, ob.contains)
    few = pts[:400]
    d_mesh = mw.clearance(few)
    assert np.abs(d_mesh - ana[:400])[near[:400]].max() <= SPACING.max()


def test_arc_checks_agree_with_analytic_spheres(images):
    lm = seg.read_label_map(images["nii"])
    mask = np.isin(lm.data, [1, 2, 3])
    verts, faces = surface_mesh(mask, lm.affine)
    ob = SegmentationObstacle("x", images["nii"], [1, 2, 3])
    worlds = {"df": DistanceFieldWorld.from_mask(mask, lm.affine),
              "mesh": MeshWorld(verts, faces, ob.contains)}
    exact = SphereWorld(CENTRES, RADII)
    rng = np.random.default_rng(7)
    radius, agree, checked = 1.5, 0, 0
    for _ in range(300):
        p = rng.uniform([-20, -20, -115], [20, 20, -30])
        R = frame_from_direction(rng.normal(size=3))
        kappa, phi, length = rng.uniform(0, 0.02), rng.uniform(0, 2 * np.pi), rng.uniform(5, 40)
        s = np.linspace(0, length, 400)
        gap = float(analytic(arc_points(p, R, kappa, phi, s)[0]).min())
        if abs(gap - radius) < SPACING.max():  # within the voxel resolution: either answer
            continue
        checked += 1
        want = exact.arc_free(p, R, kappa, phi, length, radius)
        assert want == (gap > radius)
        agree += all(w.arc_free(p, R, kappa, phi, length, radius) == want for w in worlds.values())
    assert checked > 150 and agree == checked


def _scene_dict(image: Path, representation: str = "distance_field") -> dict:
    return {"name": "spheres-seg",
            "needle": {"kappa_max": 0.02, "diameter": 1.0, "clearance": 1.0, "max_length": 200.0},
            "insertion": {"position": INSERTION.tolist()},
            "target": {"position": TARGET.tolist(), "direction": [0.0, 0.0, 1.0]},
            "obstacles": [{"type": "segmentation", "image": image.name, "labels": [1, 2, 3],
                           "representation": representation}],
            "tissue": [{"labels": [4], "mu": 0.2, "f_c": 40.0}]}


@pytest.mark.parametrize(("kind", "representation"), [("nii", "distance_field"), ("lps", "mesh")])
@pytest.mark.slow
def test_plan_keeps_clearance_from_the_analytic_spheres(images, kind, representation):
    scene = scene_mod.from_dict(_scene_dict(images[kind], representation), "spheres.yaml",
                                images[kind].parent)
    kind_of_world = MeshWorld if representation == "mesh" else DistanceFieldWorld
    assert isinstance(world_for(scene.obstacles), kind_of_world)
    result = planning.plan(scene, "force", "rgrrt", 3.0, seed=2)
    assert result.solved
    pts = result.path.sample(0.1).points
    assert np.linalg.norm(pts[0] - INSERTION) <= 0.5 + 1e-9
    assert np.linalg.norm(pts[-1] - TARGET) <= 1e-6
    assert analytic(pts).min() >= scene.needle.tube_radius - HALF_VOXEL
    # the straight line is blocked, so the plan steers around the spheres
    line = INSERTION + np.linspace(0, 1, 200)[:, None] * (TARGET - INSERTION)
    assert analytic(line).min() < scene.needle.tube_radius


def test_scene_round_trip_and_tissue_lookup(images, tmp_path):
    scene = scene_mod.from_dict(_scene_dict(images["nii"]), str(images["nii"].parent / "s.yaml"),
                                images["nii"].parent)
    assert scene.extra["tissue"] == [{"labels": [4], "mu": 0.2, "f_c": 40.0}]
    out = images["nii"].parent / "round.yaml"
    scene_mod.save(out, scene)
    again = scene_mod.load(out)
    assert again.to_dict() == scene.to_dict()
    lookup = tissue_lookup(again.obstacles, again.extra["tissue"])
    probe = np.vstack([CENTRES, INSERTION, [[500.0, 0.0, 0.0]]])
    assert lookup.tissue_at(probe).tolist() == [-1, -1, -1, 0, -1]


@pytest.mark.slow
def test_cli_from_segmentation_writes_a_plannable_scene(images, tmp_path):
    out = tmp_path / "cli.yaml"

    def cli(insertion, *extra):
        return clirun.run("scene", "from-segmentation", images["lps"], "--obstacle-labels", "1,2,3",
                          "--tissue-labels", "4:0.2:40", "--insertion", ",".join(map(str, insertion)),
                          "--target", ",".join(map(str, TARGET)), "--target-direction", "0,0,1",
                          "--out", out, *extra)

    r = cli(INSERTION)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(out.read_text())
    assert (out.parent / obj["obstacles"][0]["image"]).resolve() == images["lps"].resolve()
    assert obj["tissue"] == [{"labels": [4], "mu": 0.2, "f_c": 40.0}]
    scene = scene_mod.load(out)
    assert planning.plan(scene, "force", "rgrrt", 2.0, seed=0).solved
    out.unlink()
    r = cli(CENTRES[0])
    assert r.returncode == 2 and "insertion.position" in r.stderr and "inside" in r.stderr
    assert r.stdout == "" and not out.exists()
    # a body-surface patch: enter anywhere on a 12 mm disc normal to +z, within 0.4 rad of it
    r = cli(INSERTION, "--insertion-normal", "0,0,1", "--max-angle", "0.4", "--patch-radius", "12")
    assert r.returncode == 0, r.stderr
    scene = scene_mod.load(out)
    assert scene.insertion_radius == 12.0
    res = planning.plan(scene, "force", "rgrrt", 2.0, seed=0)
    base = res.path.start_position
    assert abs(base[2] - INSERTION[2]) <= 0.5 and np.hypot(*(base - INSERTION)[:2]) <= 12.5
    assert np.arccos(res.path.start_rotation[2, 2]) <= 0.4 + 1e-6
    assert cli(INSERTION, "--patch-radius", "12").returncode == 2


def test_bad_inputs_name_the_file_and_field(images, tmp_path):
    base = _scene_dict(images["nii"])

    def load(obj, field):
        with pytest.raises(InputError) as err:
            scene_mod.from_dict(obj, "bad.yaml", images["nii"].parent)
        assert err.value.field == field, str(err.value)
        return str(err.value)

    missing = {**base, "obstacles": [{**base["obstacles"][0], "image": "nope.nii.gz"}]}
    assert "nope.nii.gz" in load(missing, "obstacles[0].image")
    absent = {**base, "obstacles": [{**base["obstacles"][0], "labels": [1, 9]}]}
    assert "9" in load(absent, "obstacles[0].labels")
    rep = {**base, "obstacles": [{**base["obstacles"][0], "representation": "octree"}]}
    load(rep, "obstacles[0].representation")
    load({**base, "tissue": [{"labels": [8], "mu": 0.2, "f_c": 1.0}]}, "tissue[0].labels")
    load({**base, "tissue": [{"labels": [4], "mu": 0.2}]}, "tissue[0].f_c")
    load({**base, "tissue": [{"labels": [4], "mu": 0.2, "mu_rot": 0.1, "f_c": 1.0}]}, "tissue[0].mu")
    inside = {**base, "target": {"position": CENTRES[1].tolist(), "direction": [0, 0, 1]}}
    assert "inside obstacles[0]" in load(inside, "target.position")

    lab = seg.read_label_map(images["nii"]).data
    flat = tmp_path / "flat.nrrd"
    import nrrd

    nrrd.write(str(flat), np.asarray(lab, np.uint8), {"space": "left-posterior-superior",
               "space directions": np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0.0]])})
    nan = tmp_path / "nan.nii.gz"
    f = lab.astype(np.float32)
    f[3, 3, 3] = np.nan
    nib.save(nib.Nifti1Image(f, sphere_affine()), str(nan))
    noframe = tmp_path / "noframe.nii.gz"
    img = nib.Nifti1Image(lab.astype(np.uint8), sphere_affine())
    img.set_sform(None, code=0)
    img.set_qform(None, code=0)
    nib.save(img, str(noframe))
    nospace = tmp_path / "nospace.nrrd"
    nrrd.write(str(nospace), np.asarray(lab, np.uint8))
    for path, field in ((flat, "space directions"), (nan, "data"), (noframe, "sform_code"),
                        (nospace, "space")):
        with pytest.raises(InputError) as err:
            seg.read_label_map(path)
        assert err.value.source == str(path.resolve()) and err.value.field == field
    with pytest.raises(InputError, match="DICOM"):
        seg.read_label_map(tmp_path)
    from needle_ompl.anatomy.dicom_series import write_dicom_series

    files = write_dicom_series(tmp_path / "gap", np.asarray(lab, np.uint8)[:, :, :6], np.eye(4))
    files[3].unlink()  # a missing slice leaves a gap
    with pytest.raises(InputError) as err:
        seg.read_label_map(tmp_path / "gap")
    assert err.value.field == "ImagePositionPatient" and "evenly" in str(err.value)


def test_keeps_clear_from_the_cached_field_agrees_with_the_label_map(images, tmp_path):
    """Once the field is cached, the target/insertion check answers from the box's cached
    ``which`` volume; on balls near and across the sphere surfaces it agrees with the exact check
    on the whole label map (the same image in a folder with no field cache), which agrees with
    the analytic spheres away from voxel ties."""
    import shutil

    obj = _scene_dict(images["nii"])
    scene_mod.from_dict(obj, "spheres.yaml", images["nii"].parent).obstacles[0].volumes()  # cached
    cached = scene_mod.from_dict(obj, "spheres.yaml", images["nii"].parent).obstacles[0]
    assert cached._cached_volumes() is not None  # loaded from the cache, nothing built
    shutil.copy(images["nii"], tmp_path / images["nii"].name)
    uncached = scene_mod.from_dict(obj, "spheres.yaml", tmp_path).obstacles[0]
    assert uncached._cached_volumes() is None
    rng = np.random.default_rng(7)
    k = rng.integers(0, 3, 300)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    points = CENTRES[k] + directions * (RADII[k] + rng.uniform(-3.0, 6.0, 300))[:, None]
    v = cached._cached_volumes()
    assert _balls_inside(v["affine"], v["which"].shape, points, 2.0)  # the cached volume answers
    for radius in (0.5, 2.0):
        via_field = cached.keeps_clear(points, radius)
        via_labels = uncached.keeps_clear(points, radius)
        assert np.array_equal(via_field, via_labels)
        margin = analytic(points) - radius
        sure = np.abs(margin) > 2.0 * SPACING.max()
        assert np.array_equal(via_labels[sure], margin[sure] > 0) and 0 < via_labels.sum() < len(points)
    assert uncached._cached_volumes() is None  # the label-map check built no field
