"""Vessels from a CT (``scene vessels``) and the lung-biopsy scene on slicerio's chest CT."""

from __future__ import annotations

import itertools
from pathlib import Path

import nrrd
import numpy as np
import pytest
import slicerio
import yaml

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.vessels import VESSEL_COLOUR, vessel_mask
from needle_ompl.cli import main
from needle_ompl.driver import planning
from needle_ompl.scenes import chest_ct

SHIPPED = Path(__file__).resolve().parents[1] / "scenes" / "chest_ct" / chest_ct.SCENE_NAME
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


# -- the vessel mask ------------------------------------------------------------------------


def _expected_vessels(hu, lungs, threshold, min_voxels):
    """The vessel mask by plain Python: erode each lung by its 6-neighbours (the image border
    counting as lung), threshold, then flood-fill 26-connected components and keep the big ones."""
    shape = hu.shape
    inner = set()
    for lung in lungs:
        for p in map(tuple, np.argwhere(lung)):
            nbrs = [tuple(p[a] + (d if a == b else 0) for a in range(3)) for b in range(3) for d in (-1, 1)]
            if all(not all(0 <= q[a] < shape[a] for a in range(3)) or lung[q] for q in nbrs):
                inner.add(p)
    hits = {p for p in inner if hu[p] > threshold}
    out = np.zeros(shape, bool)
    seen = set()
    for p in sorted(hits):
        if p in seen:
            continue
        comp, todo = [], [p]
        seen.add(p)
        while todo:
            q = todo.pop()
            comp.append(q)
            for d in itertools.product((-1, 0, 1), repeat=3):
                r = (q[0] + d[0], q[1] + d[1], q[2] + d[2])
                if r in hits and r not in seen:
                    seen.add(r)
                    todo.append(r)
        if len(comp) >= min_voxels:
            for q in comp:
                out[q] = True
    return out


def _synthetic_ct():
    """A dark 'lung' box in air whose boundary voxels are bright (the chest wall's partial
    volume), a bright tube through it with a diagonal side branch, a speck of one voxel and one
    of two voxels, and a voxel exactly at the threshold. The box touches the image border at
    k = 0, which is no lung boundary."""
    hu = np.full((24, 22, 14), -1000.0)
    lung = np.zeros(hu.shape, bool)
    lung[2:20, 2:19, 0:12] = True
    hu[lung] = -860.0
    i, j, k = np.indices(hu.shape)
    shell = lung & ((i == 2) | (i == 19) | (j == 2) | (j == 18) | (k == 11))
    hu[shell] = 40.0
    tube = np.zeros(hu.shape, bool)
    tube[4:17, 9:11, 5:7] = True  # a 13 x 2 x 2 vessel
    tube[10, 11, 7] = True  # a branch voxel touching it only along an edge (26-connected)
    hu[tube] = 40.0
    hu[14, 15, 9] = -100.0  # a one-voxel speck
    hu[5, 15, 3] = hu[6, 16, 4] = -300.0  # a two-voxel speck (touching at a corner)
    hu[8, 5, 8] = -400.0  # exactly at the threshold: not above it
    return hu, lung, tube, shell


def test_vessel_mask_finds_the_tube_not_the_wall_nor_specks():
    hu, lung, tube, shell = _synthetic_ct()
    got = vessel_mask(hu, lung)
    assert np.array_equal(got, tube)
    assert np.array_equal(got, _expected_vessels(hu, [lung], -400.0, 3))
    every = vessel_mask(hu, lung, min_voxels=1)  # the specks come back, the wall and -400 do not
    assert np.array_equal(every, _expected_vessels(hu, [lung], -400.0, 1))
    assert every[14, 15, 9] and every[5, 15, 3] and every[6, 16, 4] and not every[8, 5, 8]
    assert not (every & shell).any() and every.sum() == tube.sum() + 3
    assert vessel_mask(hu, lung, min_voxels=2).sum() == tube.sum() + 2
    assert vessel_mask(hu, lung, threshold=-401.0, min_voxels=1)[8, 5, 8]


def test_vessel_mask_erodes_each_lung_and_keeps_the_image_border():
    hu = np.full((16, 10, 8), -900.0)
    left, right = np.zeros(hu.shape, bool), np.zeros(hu.shape, bool)
    left[1:8, 1:9, 0:7] = True
    right[8:15, 1:9, 0:7] = True
    hu[7:9, 4:6, 2:5] = 40.0  # a vessel on the boundary where the two lungs touch
    hu[3:6, 4, 0] = 40.0  # a vessel in the border slice k = 0
    one = vessel_mask(hu, left | right)
    two = vessel_mask(hu, [left, right])
    assert one[7:9, 4:6, 2:5].all() and not two[7:9, 4:6, 2:5].any()
    assert two[3:6, 4, 0].all() and np.array_equal(two, _expected_vessels(hu, [left, right], -400.0, 3))


def test_vessel_mask_names_bad_arguments():
    hu = np.zeros((4, 4, 4))
    with pytest.raises(ValueError, match="lungs\\[0\\]"):
        vessel_mask(hu, np.zeros((4, 4, 3), bool))
    with pytest.raises(ValueError, match="min_voxels"):
        vessel_mask(hu, np.zeros((4, 4, 4), bool), min_voxels=0)


# -- the vessels command ----------------------------------------------------------------------


def _slicerio_masks(seg, names):
    layers = seg["voxels"] if seg["voxels"].ndim == 4 else seg["voxels"][None]
    out = []
    for name in names:
        s = next(s for s in seg["segments"] if s["name"] == name)
        out.append(layers[s.get("layer", 0)] == s["labelValue"])
    return out


def test_vessels_command_adds_a_layer_and_keeps_every_segment(tmp_path, capsys):
    ct, seg = chest_ct.slicerio_data()
    out = tmp_path / "with_vessels.seg.nrrd"
    code = main(["scene", "vessels", str(ct), "--segmentation", str(seg), "--lungs", "right lung,left lung",
                 "--threshold", "-400", "--min-voxels", "3", "--out", str(out)])
    assert code == 0 and "vessels" in capsys.readouterr().out
    before, after = slicerio.read_segmentation(str(seg)), slicerio.read_segmentation(str(out))
    n = len(before["segments"])
    assert after["segments"][:n] == before["segments"]
    assert np.allclose(after["ijkToLPS"], before["ijkToLPS"])
    assert after["voxels"].shape == (2, *before["voxels"].shape)
    assert np.array_equal(after["voxels"][0], before["voxels"])
    (new,) = after["segments"][n:]
    assert (new["name"], new["layer"], new["labelValue"]) == ("vessels", 1, 1)
    assert np.allclose(new["color"], VESSEL_COLOUR)
    hu, _ = nrrd.read(str(ct))
    expected = vessel_mask(hu.astype(float), _slicerio_masks(before, ["right lung", "left lung"]))
    assert np.array_equal(after["voxels"][1] == 1, expected)
    assert 100 < expected.sum() < 1000  # 294 at the defaults
    from needle_ompl.anatomy.reading import read_segmentation

    names = read_segmentation(out).names()  # the project reads it back by name too
    assert names[-1] == "vessels" and names[:n] == [s["name"] for s in before["segments"]]


def _write_ct(path, data, header):
    nrrd.write(str(path), np.asarray(data), {**header, "encoding": "raw"})


@pytest.mark.parametrize("change, field", [("crop", "shape"), ("shift", "affine")])
def test_vessels_command_refuses_a_ct_on_another_grid(tmp_path, capsys, change, field):
    ct, seg = chest_ct.slicerio_data()
    data, header = nrrd.read(str(ct))
    keep = {k: header[k] for k in ("type", "space", "space directions", "space origin")}
    if change == "crop":
        data = data[:, :, :30]
    else:
        keep["space origin"] = np.asarray(keep["space origin"]) + [0.0, 0.0, 5.0]
    bad = tmp_path / "other_grid.nrrd"
    _write_ct(bad, data, keep)
    out = tmp_path / "out.seg.nrrd"
    code = main(["scene", "vessels", str(bad), "--segmentation", str(seg), "--lungs", "right lung",
                 "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and f": {field}: " in lines[0]
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["other_grid.nrrd"]


def test_vessels_command_refuses_unknown_lungs_and_a_second_vessel_segment(tmp_path, capsys):
    ct, seg = chest_ct.slicerio_data()
    out = tmp_path / "a.seg.nrrd"
    assert main(["scene", "vessels", str(ct), "--segmentation", str(seg), "--lungs", "liver",
                 "--out", str(out)]) == 2
    assert "--lungs" in capsys.readouterr().err and not out.exists()
    assert main(["scene", "vessels", str(ct), "--segmentation", str(seg), "--lungs", "5,6",
                 "--out", str(out)]) == 0
    again = tmp_path / "b.seg.nrrd"
    assert main(["scene", "vessels", str(ct), "--segmentation", str(out), "--lungs", "5,6",
                 "--out", str(again)]) == 2
    assert "already has a segment named 'vessels'" in capsys.readouterr().err and not again.exists()


# -- the chest-CT scene -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("chest_ct")
    assert main(["scene", "chest-ct", "--out", str(out)]) == 0
    return out


def _raw_lookup(seg_path):
    """(layers (L, I, J, K), RAS -> index) of a .seg.nrrd read by slicerio alone."""
    raw = slicerio.read_segmentation(str(seg_path))
    layers = raw["voxels"] if raw["voxels"].ndim == 4 else raw["voxels"][None]
    return raw, layers, np.linalg.inv(LPS_TO_RAS @ raw["ijkToLPS"])


def _labels_at(layers, inv, layer, points):
    idx = np.rint(np.asarray(points) @ inv[:3, :3].T + inv[:3, 3]).astype(int)
    assert np.all((idx >= 0) & (idx < layers.shape[1:]))
    return layers[layer][idx[:, 0], idx[:, 1], idx[:, 2]]


@pytest.mark.slow
def test_generated_scene_is_the_shipped_one_and_loads(generated):
    text = (generated / chest_ct.SCENE_NAME).read_text()
    assert yaml.safe_load(text) == yaml.safe_load(SHIPPED.read_text())
    scene = scene_mod.load(generated / chest_ct.SCENE_NAME)
    assert scene.insertion_radius >= 5.0 and scene.insertion_direction is not None
    assert [t["labels"] for t in scene.extra["tissue"]] == [["tissue"], ["right lung", "left lung"]]
    assert not (chest_ct.shipped_scene().parent / chest_ct.SEG_NAME).exists()  # never in the repo


def test_split_segmentation_holds_the_same_voxel_boxes(generated, tmp_path):
    raw, layers, inv = _raw_lookup(generated / chest_ct.SEG_NAME)
    ct, seg = chest_ct.slicerio_data()
    native = tmp_path / "native.seg.nrrd"
    assert main(["scene", "vessels", str(ct), "--segmentation", str(seg), "--lungs", "right lung,left lung",
                 "--out", str(native)]) == 0
    nraw, nlayers, ninv = _raw_lookup(native)
    assert layers.shape == (2, 128, 128, 34 * chest_ct.SLICE_SPLIT)
    assert raw["segments"][-1]["name"] == "vessels"
    rng = np.random.default_rng(0)
    idx = rng.uniform([-0.49, -0.49, -0.49], [127.49, 127.49, 33.49], (20000, 3))
    aff = LPS_TO_RAS @ nraw["ijkToLPS"]
    pts = idx @ aff[:3, :3].T + aff[:3, 3]
    for layer in (0, 1):
        assert np.array_equal(_labels_at(layers, inv, layer, pts), _labels_at(nlayers, ninv, layer, pts))


def test_insertion_patch_lies_between_ribs_and_target_inside_a_lung(generated):
    scene = yaml.safe_load((generated / chest_ct.SCENE_NAME).read_text())
    raw, layers, inv = _raw_lookup(generated / chest_ct.SEG_NAME)
    value = {s["name"]: (s.get("layer", 0), s["labelValue"]) for s in raw["segments"]}
    ins = scene["insertion"]
    c, n, radius = np.array(ins["position"]), np.array(ins["direction"]), ins["radius"]
    n = n / np.linalg.norm(n)
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    r, a, d = np.meshgrid(np.linspace(0, radius, 9), np.linspace(0, 2 * np.pi, 96), np.arange(0, 20.1, 0.5))
    column = (c + (r * np.cos(a))[..., None] * u + (r * np.sin(a))[..., None] * v
              + d[..., None] * n).reshape(-1, 3)  # the disc and the chest wall under it, 20 mm deep
    # exact distance from the column to every rib voxel (a box of the grid) near it
    affine = LPS_TO_RAS @ raw["ijkToLPS"]
    layer, rib = value["ribs"]
    centres = np.argwhere(layers[layer] == rib) @ affine[:3, :3].T + affine[:3, 3]
    centres = centres[np.linalg.norm(centres - c, axis=1) < radius + 30.0]
    half = np.abs(np.diag(affine[:3, :3])) / 2
    parts = np.array_split(column, 40)
    gap = min(float(np.linalg.norm(np.maximum(np.abs(p[:, None] - centres[None]) - half, 0.0), axis=-1).min())
              for p in parts)
    assert gap > scene["needle"]["diameter"] / 2  # a needle entering along the normal misses every rib
    world = scene_mod.load(generated / chest_ct.SCENE_NAME).obstacles[0]
    tube = scene["needle"]["diameter"] / 2 + scene["needle"]["clearance"]
    assert world.clearance(column).min() > tube  # and keeps its clearance in the planner's field
    assert _labels_at(layers, inv, 0, (c + 0.5 * n)[None])[0] == value["tissue"][1]  # under the skin
    t = np.array(scene["target"]["position"])
    lungs = [value["right lung"], value["left lung"]]
    assert any(_labels_at(layers, inv, layer, t[None])[0] == v for layer, v in lungs)
    assert _labels_at(layers, inv, value["vessels"][0], t[None])[0] != value["vessels"][1]


@pytest.mark.slow
def test_chest_ct_scene_plans_and_its_plans_keep_out_of_obstacle_voxels(generated):
    scene = scene_mod.load(generated / chest_ct.SCENE_NAME)
    raw, layers, inv = _raw_lookup(generated / chest_ct.SEG_NAME)
    value = {s["name"]: (s.get("layer", 0), s["labelValue"]) for s in raw["segments"]}
    for objective in ("force", "length"):
        result = planning.plan(scene, objective, "rgrrt", 2.0, seed=0)
        assert result.solved, objective
        pts = result.path.sample(0.5).points
        for name in chest_ct.OBSTACLES:
            layer, v = value[name]
            assert not np.any(_labels_at(layers, inv, layer, pts) == v), (objective, name)
        assert result.path.total_length < scene.needle.max_length


@pytest.mark.slow
def test_experiment_lung_runs_the_shipped_chest_ct_scene_from_scratch(tmp_path, capsys):
    out = tmp_path / "study"
    code = main(["experiment", "lung", "--scene", "chest-ct", "--runs", "1", "--time", "0.5",
                 "--workers", "1", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0 and "force planner 1/1, length planner 1/1; 1 with a force ratio" in text, text
    assert (out / "chest_ct" / chest_ct.SCENE_NAME).read_text() == SHIPPED.read_text()
    assert (out / "chest_ct" / chest_ct.SEG_NAME).exists()
    assert main(["experiment", "lung", "--scene", "chest-ct", "--runs", "1", "--time", "0.5",
                 "--out", str(out)]) == 2  # an existing study needs --resume
    assert "--resume" in capsys.readouterr().err
