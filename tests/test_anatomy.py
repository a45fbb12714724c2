"""Segmentations by name: spheres at known world positions written as a Slicer .seg.nrrd with
overlapping layers, as a TotalSegmentator-style folder of masks and as a label map with a names
file; the cropped field against the whole image's; the on-disk field cache; bad inputs."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import clirun
import numpy as np
import pytest
import yaml
from scipy import ndimage

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy import field_cache
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.anatomy.obstacle import GROWTH, SegmentationObstacle
from needle_ompl.anatomy.seg_nrrd import write_seg_nrrd
from needle_ompl.driver import planning

SHAPE = (64, 70, 52)
SPACING = np.array([1.1, 0.9, 1.3])
CENTRES = {"artery": np.array([4.0, 2.0, 8.0]), "vein": np.array([-4.0, 6.0, 12.0]),
           "nodule": np.array([2.0, -6.0, 34.0])}
RADII = {"artery": 8.0, "vein": 6.0, "nodule": 4.0}
INSERTION = np.array([0.0, 0.0, -26.0])
VOXEL = float(np.linalg.norm(SPACING))


def grid_affine() -> np.ndarray:
    """Index -> RAS mm: spacing 1.1 x 0.9 x 1.3, turned 20 deg about z and 10 deg about x."""
    a, b = np.radians(20.0), np.radians(10.0)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    A = np.eye(4)
    A[:3, :3] = rz @ rx @ np.diag(SPACING)
    centre = (np.array(SHAPE) - 1) / 2.0
    A[:3, 3] = np.array([0.0, 0.0, 4.0]) - A[:3, :3] @ centre
    return A


def voxel_centres() -> np.ndarray:
    A = grid_affine()
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), -1).reshape(-1, 3)
    return idx @ A[:3, :3].T + A[:3, 3]


def ball(name: str) -> np.ndarray:
    return (np.linalg.norm(voxel_centres() - CENTRES[name], axis=1) <= RADII[name]).reshape(SHAPE)


def analytic(points: np.ndarray, names=("artery", "vein")) -> np.ndarray:
    return np.min([np.linalg.norm(points - CENTRES[n], axis=1) - RADII[n] for n in names], axis=0)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """The same anatomy in the three named forms (artery and vein overlap)."""
    d = tmp_path_factory.mktemp("anatomy")
    A = grid_affine()
    art, vein, nod = ball("artery"), ball("vein"), ball("nodule")
    assert (art & vein).any()  # they overlap: a label map must drop part of one of them
    layers = np.zeros((2, *SHAPE), np.uint8)
    layers[0][art] = 1
    layers[0][nod] = 3
    layers[1][vein] = 2
    write_seg_nrrd(d / "spheres.seg.nrrd", layers, A,
                   [("artery", 1, 0, (0.8, 0.1, 0.1)), ("vein", 2, 1, (0.1, 0.2, 0.8)),
                    ("nodule", 3, 0, (0.2, 0.8, 0.2))])
    folder = d / "masks"
    folder.mkdir()
    for name, m in (("artery", art), ("vein", vein), ("nodule", nod)):
        write_nifti(folder / f"{name}.nii.gz", m.astype(np.uint8), A)
    lab = np.full(SHAPE, 4, np.uint8)
    lab[art] = 1
    lab[vein] = 2
    lab[nod] = 3
    write_nifti(d / "labels.nii.gz", lab, A)
    (d / "names.json").write_text(json.dumps({"1": "artery", "2": "vein", "3": "nodule", "4": "tissue"}))
    (d / "names.ctbl").write_text("# Slicer colour table\n0 background 0 0 0 0\n1 artery 200 20 20 255\n"
                                  "2 vein 20 40 200 255\n3 nodule 40 200 40 255\n4 tissue 230 200 180 255\n")
    return {"seg": d / "spheres.seg.nrrd", "folder": folder, "labels": d / "labels.nii.gz",
            "names": d / "names.json", "ctbl": d / "names.ctbl"}


def cli(*argv, cwd=None) -> subprocess.CompletedProcess:
    return clirun.run(*argv, cwd=cwd)


def from_segmentation(inputs, kind: str, out: Path, *extra) -> subprocess.CompletedProcess:
    names = ["--label-names", inputs["names"]] if kind == "labels" else []
    return cli("scene", "from-segmentation", inputs[kind], "--obstacle-labels", "artery,vein",
               "--target-structure", "nodule", "--insertion", ",".join(map(str, INSERTION)),
               "--max-length", 90, *names, "--out", out, *extra)


@pytest.mark.parametrize("kind", ["seg", "folder", "labels"])
@pytest.mark.slow
def test_structures_by_name_land_where_the_spheres_are(inputs, kind, tmp_path):
    out = tmp_path / "s.yaml"
    r = from_segmentation(inputs, kind, out)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(out.read_text())
    assert obj["obstacles"][0]["labels"] == ["artery", "vein"]
    # the deepest point of the nodule is its centre, to a voxel
    assert np.linalg.norm(np.array(obj["target"]["position"]) - CENTRES["nodule"]) <= VOXEL
    assert "direction" not in obj["target"]  # the arrival direction is free unless given
    scene = scene_mod.load(out)
    ob = scene.obstacles[0]
    rng = np.random.default_rng(3)
    pts = rng.uniform(-16, 22, (3000, 3))
    ana = analytic(pts)
    near = (ana > 0) & (ana < 10.0)  # (inside a union of balls, min of their distances is no SDF)
    assert np.abs(ob.clearance(pts) - ana)[near].max() <= SPACING.max()
    inside = pts[ana < -1.5]
    assert ob.contains(inside).all() and not ob.contains(pts[ana > 1.5]).any()


def test_overlapping_layers_are_all_honoured(inputs, tmp_path):
    """The vein lives in a second layer, where it overlaps the artery: both are obstacles."""
    ob = SegmentationObstacle(inputs["seg"].name, inputs["seg"], ["vein"], cache_dir=tmp_path)
    only_vein = analytic(voxel_centres(), ("vein",)) < -1.0
    overlap = only_vein & (analytic(voxel_centres(), ("artery",)) < -1.0)
    assert overlap.any()
    assert ob.contains(voxel_centres()[overlap]).all()
    art = SegmentationObstacle(inputs["seg"].name, inputs["seg"], ["artery"], cache_dir=tmp_path)
    assert art.contains(voxel_centres()[overlap]).all()
    assert [s.name for s in art.segmentation.structures] == ["artery", "vein", "nodule"]
    assert art.segmentation.structures[1].colour == pytest.approx((0.1, 0.2, 0.8))


def test_names_from_a_slicer_colour_table(inputs, tmp_path):
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", inputs["labels"], "--label-names", inputs["ctbl"],
            "--obstacle-labels", "artery,2", "--target", "2,-6,34", "--insertion", "0,0,-26",
            "--tissue-labels", "tissue:0.2:40", "--max-length", 90, "--out", out)
    assert r.returncode == 0, r.stderr
    scene = scene_mod.load(out)
    ob = scene.obstacles[0]
    assert [s.name for s in ob.structures] == ["artery", "vein"]
    assert ob.segmentation.structures[0].colour == pytest.approx((200 / 255, 20 / 255, 20 / 255))
    from needle_ompl.anatomy.tissue import tissue_lookup

    lookup = tissue_lookup(scene.obstacles, scene.extra["tissue"])
    probe = np.array([INSERTION + [0, 0, 5.0], CENTRES["nodule"], CENTRES["artery"]])
    assert lookup.tissue_at(probe).tolist() == [0, -1, -1]


def full_field(mask: np.ndarray) -> np.ndarray:
    """The whole image's signed distance by scipy (the module's definition, independently)."""
    c = min(0.5 * SPACING.max(), 0.9 * SPACING.min())
    d_out = ndimage.distance_transform_edt(~mask, sampling=SPACING)
    d_in = ndimage.distance_transform_edt(mask, sampling=SPACING)
    return np.where(mask, c - d_in, d_out - c)


@pytest.mark.slow
def test_cropped_field_equals_the_full_field_and_plans_stay_inside(inputs, tmp_path):
    out = tmp_path / "s.yaml"
    assert from_segmentation(inputs, "seg", out, "--max-length", 62).returncode == 0
    scene = scene_mod.load(out)
    ob = scene.obstacles[0]
    v = ob.volumes()
    box = v["box"]
    assert np.prod([s.stop - s.start for s in box]) < 0.6 * np.prod(SHAPE)  # a real crop
    full = full_field(ball("artery") | ball("vein"))[box]
    sdf = np.asarray(v["sdf"])
    exact = np.abs(full) <= GROWTH
    assert exact.mean() > 0.3
    np.testing.assert_allclose(sdf[exact], full[exact], atol=1e-4)
    assert (sdf[~exact] >= GROWTH - 1e-4).all()
    # a plan never needs a point outside the box
    res = planning.plan(scene, "force", "rgrrt", seed=1, iterations=20_000)
    assert res.solved
    pts = res.path.sample(0.2).points
    inv = np.linalg.inv(v["affine"])
    idx = pts @ inv[:3, :3].T + inv[:3, 3]
    assert (idx >= -0.5).all() and (idx <= np.array(sdf.shape) - 0.5).all()
    assert analytic(pts).min() >= scene.needle.tube_radius - SPACING.max() / 2


def test_field_cache_is_reused_and_rebuilt_when_the_image_changes(inputs, tmp_path):
    image = tmp_path / "labels.nii.gz"
    image.write_bytes(inputs["labels"].read_bytes())
    (tmp_path / "names.json").write_text(inputs["names"].read_text())
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", image, "--label-names", tmp_path / "names.json",
            "--obstacle-labels", "artery,vein", "--target-structure", "nodule", "--insertion", "0,0,-26",
            "--max-length", 90, "--out", out)
    assert r.returncode == 0, r.stderr
    counts = field_cache.COUNTS
    before = dict(counts)
    scene_mod.load(out).obstacles[0].world()  # the catalogue cached; the field built on first use
    assert counts["built"] == before["built"] + 1 and counts["loaded"] >= before["loaded"] + 1
    before = dict(counts)
    first = scene_mod.load(out)
    first.obstacles[0].world()
    assert counts["built"] == before["built"] and counts["loaded"] >= before["loaded"] + 2
    # a changed image: the catalogue and the field are built again, the old entry stays unused
    lab = np.asarray(__import__("nibabel").load(str(image)).dataobj).copy()
    lab[np.linalg.norm(voxel_centres() - [10.0, -10.0, 0.0], axis=1).reshape(SHAPE) <= 4.0] = 1
    write_nifti(image, lab, grid_affine())
    before = dict(counts)
    again = scene_mod.load(out)
    p = np.array([[10.0, -10.0, 0.0]])
    assert again.obstacles[0].clearance(p)[0] < 0 < first.obstacles[0].clearance(p)[0]
    assert counts["built"] == before["built"] + 2
    before = dict(counts)
    scene_mod.load(out).obstacles[0].world()
    assert counts["built"] == before["built"]


@pytest.mark.slow
def test_unwritable_cache_folder_keeps_the_field_in_memory(inputs, tmp_path):
    for key in ("labels", "names"):
        (tmp_path / inputs[key].name).write_bytes(inputs[key].read_bytes())
    (tmp_path / field_cache.CACHE_DIR).write_text("a file where the cache folder would go")
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", tmp_path / "labels.nii.gz",
            "--label-names", tmp_path / "names.json", "--obstacle-labels", "artery,vein",
            "--target", "2,-6,34", "--insertion", "0,0,-26",
            "--max-length", 90, "--out", out)
    assert r.returncode == 0, r.stderr
    notes = [line for line in r.stderr.splitlines() if line]
    assert len(notes) == 1 and "cannot write the field cache" in notes[0]
    r = cli("plan", out, "--time", "1", "--seed", "0", "--out", tmp_path / "plan.json")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("option", ["--insertion", "--target", "--target-direction", "--insertion-normal"])
def test_negative_values_parse_in_every_vector_option(inputs, tmp_path, option):
    out = tmp_path / "s.yaml"
    values = {"--insertion": "-0.0,-0.5,-26", "--target": "2,-6,34", "--target-direction": "-0.01,-0.01,1",
              "--insertion-normal": "-0.0,-0.0,1"}
    extra = ["--max-angle", "0.5"] if option == "--insertion-normal" else []
    argv = ["scene", "from-segmentation", inputs["labels"], "--label-names", inputs["names"],
            "--obstacle-labels", "artery,vein", "--max-length", "90", "--out", out, *extra]
    for flag in ("--insertion", "--target", "--target-direction"):
        argv += [flag, values[flag]]
    if option == "--insertion-normal":
        argv += [option, values[option]]
    r = cli(*argv)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(out.read_text())
    assert obj["insertion"]["position"] == [-0.0, -0.5, -26.0]
    d = np.array(obj["target"]["direction"])
    assert np.allclose(d, np.array([-0.01, -0.01, 1.0]) / np.linalg.norm([-0.01, -0.01, 1.0]))


def one_line_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_bad_inputs_exit_2_with_one_line_and_write_nothing(inputs, tmp_path):
    out = tmp_path / "s.yaml"
    base = ["--target", "2,-6,34", "--insertion", "0,0,-26", "--max-length", "90", "--out", out]
    r = cli("scene", "from-segmentation", inputs["seg"], "--obstacle-labels", "artery,aorta", *base)
    one_line_error(r, "aorta", "artery, vein, nodule", "--obstacle-labels")
    r = cli("scene", "from-segmentation", inputs["seg"], "--obstacle-labels", "artery",
            "--target-structure", "liver", "--insertion", "0,0,-26", "--out", out)
    one_line_error(r, "liver", "--target-structure")
    # masks on different grids
    odd = tmp_path / "odd"
    odd.mkdir()
    for f in inputs["folder"].iterdir():
        (odd / f.name).write_bytes(f.read_bytes())
    shifted = grid_affine()
    shifted[:3, 3] += 1.0
    write_nifti(odd / "vein.nii.gz", ball("vein").astype(np.uint8), shifted)
    one_line_error(cli("scene", "from-segmentation", odd, "--obstacle-labels", "artery", *base),
                   "vein.nii.gz", "grid")
    # an empty structure
    write_nifti(odd / "vein.nii.gz", np.zeros(SHAPE, np.uint8), grid_affine())
    one_line_error(cli("scene", "from-segmentation", odd, "--obstacle-labels", "artery,vein", *base),
                   "vein", "no voxels")
    # a .seg.nrrd without segments
    import slicerio

    seg = slicerio.read_segmentation(str(inputs["seg"]))
    seg["segments"] = []
    empty = tmp_path / "empty.seg.nrrd"
    slicerio.write_segmentation(str(empty), seg)
    one_line_error(cli("scene", "from-segmentation", empty, "--obstacle-labels", "1", *base),
                   "empty.seg.nrrd", "no segments")
    # a truncated .nii.gz
    cut = tmp_path / "cut.nii.gz"
    cut.write_bytes(inputs["labels"].read_bytes()[: inputs["labels"].stat().st_size // 2])
    one_line_error(cli("scene", "from-segmentation", cut, "--obstacle-labels", "1", *base), "cut.nii.gz")
    # a singular voxel-to-world transform
    flat = grid_affine()
    flat[:3, 2] = 0.0
    sing = tmp_path / "singular.nii.gz"
    import nibabel as nib

    header = nib.Nifti1Header()
    header.set_data_shape(SHAPE)
    header.set_data_dtype(np.uint8)
    for row, key in enumerate(("srow_x", "srow_y", "srow_z")):
        header[key] = flat[row]
    header["sform_code"], header["qform_code"] = 1, 0
    nib.save(nib.Nifti1Image(np.ones(SHAPE, np.uint8), None, header=header), str(sing))
    one_line_error(cli("scene", "from-segmentation", sing, "--obstacle-labels", "1", *base),
                   "singular.nii.gz", "singular")
    # a names file that is not a mapping
    bad_names = tmp_path / "names.json"
    bad_names.write_text(json.dumps(["artery", "vein"]))
    one_line_error(cli("scene", "from-segmentation", inputs["labels"], "--label-names", bad_names,
                       "--obstacle-labels", "artery", *base), "names.json", "mapping")
    assert not out.exists()


def test_scene_file_errors_name_the_field(inputs, tmp_path):
    obj = {"insertion": {"position": INSERTION.tolist()}, "target": {"position": [2.0, -6.0, 34.0]},
           "needle": {"max_length": 90.0},
           "obstacles": [{"type": "segmentation", "image": str(inputs["seg"]),
                          "labels": ["artery", "spleen"]}]}
    from needle_ompl.errors import InputError

    with pytest.raises(InputError) as err:
        scene_mod.from_dict(obj, "s.yaml", tmp_path)
    assert err.value.field == "obstacles[0].labels" and "spleen" in str(err.value)
    obj["obstacles"][0]["labels"] = ["artery"]
    obj["tissue"] = [{"labels": ["lungs"], "mu": 0.2, "f_c": 30.0}]
    with pytest.raises(InputError) as err:
        scene_mod.from_dict(obj, "s.yaml", tmp_path)
    assert err.value.field == "tissue[0].labels"


@pytest.mark.slow
def test_a_dicom_folder_is_told_apart_by_content(inputs, tmp_path):
    """Slices without a .dcm suffix are still a DICOM series (a label map), not a mask folder."""
    from needle_ompl.anatomy.dicom_series import write_dicom_series

    lab = np.asarray(__import__("nibabel").load(str(inputs["labels"])).dataobj)
    folder = tmp_path / "series"
    for f in write_dicom_series(folder, lab, grid_affine()):
        f.rename(f.with_suffix(""))
    out = tmp_path / "s.yaml"
    r = cli("scene", "from-segmentation", folder, "--label-names", inputs["names"],
            "--obstacle-labels", "artery,vein", "--target-structure", "nodule", "--insertion", "0,0,-26",
            "--max-length", 90, "--out", out)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(out.read_text())
    assert np.linalg.norm(np.array(obj["target"]["position"]) - CENTRES["nodule"]) <= VOXEL


def test_thin_structures_on_thick_slices_keep_their_voxel_boxes(tmp_path):
    """A bar one voxel across on 0.8 x 0.8 x 5 mm slices: every point of its voxel boxes, up to
    +-2 mm from the slice centre along the thick axis, is in collision (the box distance to it
    is 0), and free space 1.5 mm beyond the faces is seen as free; checked against the exact
    distance to the voxel boxes."""
    shape, spacing = (40, 40, 9), np.array([0.8, 0.8, 5.0])
    A = np.diag([*spacing, 1.0])
    lab = np.zeros(shape, np.uint8)
    lab[20, 5:35, 4] = 1  # 0.8 mm wide, 24 mm long, one 5-mm slice
    write_nifti(tmp_path / "bar.nii.gz", lab, A)
    ob = SegmentationObstacle("bar.nii.gz", tmp_path / "bar.nii.gz", [1], cache_dir=tmp_path)
    rng = np.random.default_rng(0)
    lo = np.array([20 * 0.8 - 0.4, 5 * 0.8 - 0.4, 4 * 5.0 - 2.5])
    hi = np.array([20 * 0.8 + 0.4, 34 * 0.8 + 0.4, 4 * 5.0 + 2.5])
    pts = rng.uniform(lo - 4.0, hi + 4.0, (20000, 3))
    box_distance = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=1)
    d = ob.clearance(pts)
    inner = np.all((pts > lo + [0.1, 1.0, 0.5]) & (pts < hi - [0.1, 1.0, 0.5]), axis=1)
    assert inner.sum() > 30 and (d[inner] <= 0.0).all()  # the whole slab, not a sheet
    far = box_distance > 1.5
    assert (d[far] > 0.0).all()
    assert np.abs(d - box_distance)[(box_distance > 0.5) & (box_distance < 3.0)].max() <= 0.8
