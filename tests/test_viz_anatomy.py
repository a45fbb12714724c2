"""The viewer on real anatomy: structures in their colours, the legend, the camera on the
needle's corridor and CT slices through the target, cropped to it (slicerio's chest CT and
segmentation); a skin-entry scene's body surface and its ranked alternatives (test_skin's
TotalSegmentator-style synthetic body)."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np
import pytest
import slicerio
import umsgpack

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.anatomy.reading import read_segmentation
from needle_ompl.driver import planning
from needle_ompl.driver.alternatives import alternatives
from needle_ompl.errors import InputError
from needle_ompl.viz import (
    anatomy_colours,
    colours,
    image_planes,
    meshcat_anatomy,
    meshcat_obstacles,
    meshcat_scene,
    meshcat_skin,
    static,
)

DATA = Path(slicerio.__file__).parent / "data"
SEG = DATA / "Segmentation.seg.nrrd"
CT = DATA / "CTChest4.nrrd"
INSERTION = "81.1,92,-130.25"
"""RAS mm, just anterior of the chest wall in front of the right lung, clear of the ribs."""
DEFAULT = Path(__file__).resolve().parents[1] / "scenes" / "default.yaml"


def cli(*args: str) -> int:
    from needle_ompl.cli import main

    return main(list(args))


def chest_scene(folder: Path, labels: str, max_length: float) -> Path:
    out = folder / "chest.yaml"
    assert cli("scene", "from-segmentation", str(SEG), "--obstacle-labels", labels,
               "--target-structure", "right lung", "--insertion", INSERTION,
               "--max-length", str(max_length), "--out", str(out)) == 0
    return out


@pytest.fixture(scope="module")
def chest(tmp_path_factory) -> tuple[Path, Path]:
    """(scene, force plan) on the chest: ribs as obstacle, target deep in the right lung."""
    folder = tmp_path_factory.mktemp("chest")
    path = chest_scene(folder, "ribs", 150.0)
    result = planning.plan(scene_mod.load(path), "force", "rgrrt", seed=1, iterations=20_000)  # any machine
    assert result.solved
    plan = folder / "force.json"
    plan.write_text(json.dumps(planning.plan_to_dict(result)))
    return path, plan


@pytest.fixture(scope="module")
def wide_chest(tmp_path_factory) -> scene_mod.Scene:
    """Three obstacle structures, all within the needle's reach (a long needle)."""
    folder = tmp_path_factory.mktemp("wide")
    return scene_mod.load(chest_scene(folder, "ribs,thoracic vertebral column,left lung", 400.0))


def unpack(node) -> dict:
    return umsgpack.unpackb(node.object)["object"]


def world_positions(node) -> np.ndarray:
    """The vertices (mm) of the mesh drawn at ``node``: its geometry plus the node's offset."""
    attrs = unpack(node)["geometries"][0]["data"]["attributes"]
    local = np.frombuffer(attrs["position"]["array"].data, np.float32).reshape(-1, 3)
    offset = np.reshape(umsgpack.unpackb(node.transform)["matrix"], (4, 4)).T[:3, 3]
    return (local + offset) / meshcat_scene.MM


def properties(node) -> dict[str, object]:
    """The node's set_property values (last one wins)."""
    return {(d := umsgpack.unpackb(p))["property"]: d["value"] for p in node.properties}


def rgb255(colour) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(c))) for c in colour[:3])


# --------------------------------------------------------------------------------------------
# Colours


def test_structures_keep_the_colours_of_the_file():
    raw = slicerio.read_segmentation(str(SEG))
    seg = read_segmentation(SEG)
    got = anatomy_colours.structure_colours(seg.structures)
    want = {s["name"]: rgb255(s["color"]) for s in raw["segments"]}
    assert {s.name: c for s, c in zip(seg.structures, got, strict=True)} == want
    assert len(want) == 7


def test_structures_without_colours_follow_the_convention_by_name(tmp_path):
    data = np.zeros((8, 8, 8), np.uint8)
    for v in range(1, 6):
        data[v, 2:5, 2:5] = v
    write_nifti(tmp_path / "labels.nii.gz", data, np.diag([1.5, 1.5, 2.0, 1.0]))
    names = tmp_path / "names.json"
    names.write_text(json.dumps({"1": "aorta", "2": "portal_vein", "3": "rib_left_3", "4": "liver",
                                 "5": "spleen"}))
    seg = read_segmentation(tmp_path / "labels.nii.gz", names)
    assert all(s.colour is None for s in seg.structures)
    got = dict(zip(seg.names(), anatomy_colours.structure_colours(seg.structures), strict=True))
    red, blue, ivory = (anatomy_colours.conventional_colour(n) for n in ("artery", "vein", "bone"))
    assert got["aorta"] == red and got["portal_vein"] == blue and got["rib_left_3"] == ivory
    assert got["liver"] == anatomy_colours.PALETTE[0] and got["spleen"] == anatomy_colours.PALETTE[1]
    assert len(set(got.values())) == 5


@pytest.mark.parametrize("name,rule", [
    ("Vertebral ARTERY", "artery"), ("pulmonary_arteries", "artery"), ("Superior vena cava", "vein"),
    ("bronchial vein", "vein"), ("portal", "vein"), ("vessels", "vessel"), ("Trachea", "airway"),
    ("left main bronchus", "airway"), ("sciatic_nerve", "nerve"), ("femur_left", "bone"),
    ("Sternum", "bone"), ("vertebrae_T7", "bone"), ("skull", "bone"), ("clavicula_left", "bone"),
    ("lung", None), ("tumour", None),
])
def test_the_naming_rule(name, rule):
    want = None if rule is None else anatomy_colours.conventional_colour(rule)
    assert anatomy_colours.conventional_colour(name) == want
    palette = set(anatomy_colours.PALETTE)
    assert len(palette) == len(anatomy_colours.PALETTE)
    assert not palette & {c for _, c in anatomy_colours.CONVENTION}


# --------------------------------------------------------------------------------------------
# The scene


def test_one_node_per_structure_in_its_colour_and_in_the_legend(wide_chest):
    from PIL import Image

    ob = wide_chest.obstacles[0]
    window, built = static.record([], wide_chest, options=meshcat_scene.ViewOptions(frames=0))
    group = window.tree["meshcat"]["obstacles"]["000_segmentationobstacle"]
    assert group.object is None  # no single grey mesh any more
    want = dict(zip([s.name for s in ob.structures], anatomy_colours.structure_colours(ob.structures),
                    strict=True))
    assert set(group) == set(want) == {"ribs", "thoracic vertebral column", "left lung"}
    raw = {s["name"]: rgb255(s["color"]) for s in slicerio.read_segmentation(str(SEG))["segments"]}
    low, high = wide_chest.bounds_low, wide_chest.bounds_high
    for name, colour in want.items():
        assert colour == raw[name]
        obj = unpack(group[name])
        material = obj["materials"][0]
        assert material["color"] == colours.hex_colour(colour)
        assert material["side"] == 0 and material["transparent"]  # front faces: seen from inside too
        local = np.frombuffer(obj["geometries"][0]["data"]["attributes"]["position"]["array"].data,
                              np.float32).reshape(-1, 3)
        offset = np.reshape(umsgpack.unpackb(group[name].transform)["matrix"], (4, 4)).T[:3, 3]
        verts = (local + offset) / meshcat_scene.MM  # each placed at its centre (mm -> m inside)
        assert len(verts) > 100 and np.all(verts >= low - 1) and np.all(verts <= high + 1)
        assert np.abs(local.min(axis=0) + local.max(axis=0)).max() < 1e-6
    assert dict(built.structures) == want
    # the legend panel shows each structure's swatch, and the target marker is still its own
    hud = window.tree["Cameras"]["default"]["rotated"]["<object>"]["hud"]
    legend = unpack(hud["legend"])
    props = [umsgpack.unpackb(p) for p in hud["legend"].properties]
    assert {"property": "renderOrder", "value": meshcat_scene.HUD_RENDER_ORDER}.items() <= props[-1].items()
    png = base64.b64decode(legend["images"][0]["url"].split(",", 1)[1])
    pixels = {tuple(p[:3]) for p in np.asarray(Image.open(io.BytesIO(png)).convert("RGBA")).reshape(-1, 4)
              if p[3] == 255}
    assert set(want.values()) <= pixels
    target = unpack(window.tree["meshcat"]["markers"]["target"])
    assert target["materials"][0]["color"] not in {colours.hex_colour(c) for c in want.values()}


def test_legend_keeps_the_plans_and_adds_the_structures(chest):
    scene_path, plan_path = chest
    scene = scene_mod.load(scene_path)
    views = colours.plan_views([(json.loads(plan_path.read_text()), str(plan_path))])
    window, built = static.record(views, scene, options=meshcat_scene.ViewOptions(frames=2))
    assert built.structures == (("ribs", rgb255(scene.obstacles[0].structures[0].colour)),)
    key = meshcat_scene.plan_key(0, views[0])
    assert {f"/meshcat/plans/{key}/f_perp", f"{meshcat_scene.HUD}/legend"} <= set(built.paths)
    png, aspect = colours.legend_png([("force", (230, 159, 0), "detail")], ["a note"],
                                     swatches=[("ribs", (253, 232, 158)), ("aorta", (214, 39, 40))])
    plain, plain_aspect = colours.legend_png([("force", (230, 159, 0), "detail")], ["a note"])
    assert aspect < plain_aspect  # two more rows, same width


def test_camera_frames_the_corridor_not_the_image(chest):
    scene_path, plan_path = chest
    scene = scene_mod.load(scene_path)
    plan = json.loads(plan_path.read_text())
    views = colours.plan_views([(plan, str(plan_path))])
    _, built = static.record(views, scene, options=meshcat_scene.ViewOptions(frames=0))
    lo, hi = built.box
    pts = np.vstack([scene.insertion, scene.target, np.asarray(plan["points"])])
    margin = meshcat_scene.CORRIDOR_MARGIN
    assert np.all(pts.min(axis=0) - margin >= lo - 1e-9) and np.all(pts.max(axis=0) + margin <= hi + 1e-9)
    assert np.all(lo <= pts.min(axis=0) - margin + 1e-9)
    img_lo, img_hi = read_segmentation(SEG).bounds()
    assert np.linalg.norm(hi - lo) < 0.45 * np.linalg.norm(img_hi - img_lo)
    assert np.prod(hi - lo) < 0.05 * np.prod(img_hi - img_lo)
    np.testing.assert_allclose(built.centre, 0.5 * (lo + hi))


def test_sphere_scenes_still_frame_their_obstacles():
    scene = scene_mod.load(DEFAULT)
    markers = meshcat_scene.Markers.from_scene(scene)
    _, built = static.record([], scene, markers, meshcat_scene.ViewOptions(frames=0))
    lo, hi = built.box
    for ob in scene.obstacles:
        ext = np.clip(np.vstack([ob.center - ob.radius, ob.center + ob.radius]), scene.bounds_low,
                      scene.bounds_high)
        assert np.all(ext[0] >= lo - 1e-9) and np.all(ext[1] <= hi + 1e-9)
    pts = np.vstack([scene.insertion, scene.target])
    assert np.any(lo < pts.min(axis=0) - 1.0) or np.any(hi > pts.max(axis=0) + 1.0)
    assert built.structures == ()


# --------------------------------------------------------------------------------------------
# CT planes


def test_ct_reads_in_ras_like_the_segmentation():
    import nrrd

    img = image_planes.read_image(CT)
    header = nrrd.read_header(str(CT))
    lps = np.eye(4)
    lps[:3, :3] = np.asarray(header["space directions"], float).T
    lps[:3, 3] = header["space origin"]
    np.testing.assert_allclose(img.affine, np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps)
    np.testing.assert_allclose(img.affine, read_segmentation(SEG).affine, atol=1e-4)  # the same grid
    assert img.data.shape == (128, 128, 34) and img.data.min() < -1000
    assert image_planes.default_window(img) == image_planes.CT_WINDOW


def check_planes(img: image_planes.Image, planes, point: np.ndarray) -> None:
    inv = np.linalg.inv(img.affine)
    shape = np.array(img.data.shape)
    target_index = inv[:3, :3] @ point + inv[:3, 3]
    assert sorted(p.axis for p in planes) == [0, 1, 2]
    for p in planes:
        a, b = (k for k in range(3) if k != p.axis)
        idx = p.corners @ inv[:3, :3].T + inv[:3, 3]
        np.testing.assert_allclose(idx[:, p.axis], p.index, atol=1e-6)
        np.testing.assert_allclose(idx[:, a], [-0.5, shape[a] - 0.5] * 2, atol=1e-6)
        np.testing.assert_allclose(idx[:, b], [-0.5, -0.5, shape[b] - 0.5, shape[b] - 0.5], atol=1e-6)
        assert abs(target_index[p.axis] - p.index) <= 0.5 + 1e-9  # through the target's voxel
        # the plane's edges run along the affine's columns (the image's own orientation)
        np.testing.assert_allclose(p.corners[1] - p.corners[0], img.affine[:3, a] * shape[a], atol=1e-6)
        np.testing.assert_allclose(p.corners[2] - p.corners[0], img.affine[:3, b] * shape[b], atol=1e-6)
        cut = [slice(None)] * 3
        cut[p.axis] = p.index
        np.testing.assert_array_equal(p.pixels, image_planes.window_pixels(img.data[tuple(cut)], p.window))
        assert p.pixels.shape == (shape[a], shape[b]) and p.pixels.dtype == np.uint8


def test_ct_planes_pass_through_the_target_with_the_image_orientation(chest):
    scene = scene_mod.load(chest[0])
    img = image_planes.read_image(CT)
    planes = image_planes.orthogonal_planes(img, scene.target)
    assert [p.name for p in planes] == ["sagittal", "coronal", "axial"]
    check_planes(img, planes, scene.target)
    assert 0 < planes[2].pixels.mean() < 255 and planes[2].pixels.std() > 20  # real anatomy, windowed

    options = meshcat_scene.ViewOptions(frames=0, planes=tuple(planes))
    window, built = static.record([], scene, options=options)
    assert [p.name for p in built.planes] == [p.name for p in planes]
    for p in built.planes:  # as drawn: cropped (test_ct_slices_are_cropped_to_the_framed_box)
        assert f"/meshcat/image/{p.name}" in built.paths
        node = window.tree["meshcat"]["image"][p.name]
        obj = unpack(node)
        attrs = obj["geometries"][0]["data"]["attributes"]
        np.testing.assert_allclose(world_positions(node), p.corners, atol=1e-3)
        uv = np.frombuffer(attrs["uv"]["array"].data, np.float32).reshape(-1, 2)
        np.testing.assert_array_equal(uv, [[0, 1], [0, 0], [1, 1], [1, 0]])  # pixel (0, 0) at corner 0
        assert obj["textures"] and obj["images"][0]["url"].startswith("data:image/png;base64,")


def test_planes_of_an_oblique_flipped_nifti(tmp_path):
    import nibabel as nib

    c, s = np.cos(0.4), np.sin(0.4)
    affine = np.eye(4)
    affine[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([0.8, -1.2, 2.5])
    affine[:3, 3] = [10.0, -20.0, 5.0]
    data = np.random.default_rng(0).normal(40, 30, (20, 16, 12)).astype(np.float32)
    img = nib.Nifti1Image(data, affine)
    img.set_sform(affine, 1)
    nib.save(img, tmp_path / "mr.nii.gz")
    im = image_planes.read_image(tmp_path / "mr.nii.gz")
    np.testing.assert_allclose(im.affine, affine, atol=1e-6)
    point = (affine @ [7.2, 3.9, 8.4, 1.0])[:3]
    planes = image_planes.orthogonal_planes(im, point)
    check_planes(im, planes, point)
    assert [p.index for p in planes] == [7, 4, 8]
    window = image_planes.default_window(im)  # not a CT: percentiles
    np.testing.assert_allclose(window, np.percentile(data, [1, 99]), rtol=1e-6)


def test_view_with_image_writes_the_planes(chest, tmp_path, capsys):
    scene_path, plan_path = chest
    plain, out = tmp_path / "plain.html", tmp_path / "v.html"
    capsys.readouterr()
    assert cli("view", str(plan_path), "--scene", str(scene_path), "--html", str(plain), "--frames", "0") == 0
    code = cli("view", str(plan_path), "--scene", str(scene_path), "--html", str(out), "--frames", "0",
               "--image", str(CT), "--image-window", "-1000,400")
    stdout, err = capsys.readouterr()
    assert code == 0, err
    assert stdout.splitlines()[-1].startswith(f"wrote {out}")
    scene = scene_mod.load(scene_path)
    planes = image_planes.orthogonal_planes(image_planes.read_image(CT), scene.target, (-1000.0, 400.0))
    views = colours.plan_views([(json.loads(plan_path.read_text()), str(plan_path))], spacing=1.0)
    _, built = static.record(views, scene, options=meshcat_scene.ViewOptions(frames=0, planes=tuple(planes)))
    pngs = sum(len(image_planes.plane_png(p)) for p in built.planes)  # base64 commands: ~16/9 of it
    assert out.stat().st_size - plain.stat().st_size > 1.5 * pngs


@pytest.mark.parametrize("kind,message", [
    ("missing", "no such file"), ("garbage", "cannot read NRRD"), ("flat", "expected a 3-D image"),
    ("suffix", "unknown image format"), ("elsewhere", "outside the image"), ("window", "LO,HI"),
    ("truncated", "cannot read"), ("folder", "is a folder"),
])
def test_bad_image_is_a_one_line_error(chest, tmp_path, capsys, kind, message):
    import nrrd

    scene_path, plan_path = chest
    image = tmp_path / "ct.nrrd"
    extra: list[str] = []
    if kind == "garbage":
        image.write_bytes(b"NRRD0004\nthis is not a header\n")
    elif kind == "flat":
        nrrd.write(str(image), np.zeros((16, 16), np.int16),
                   {"space": "left-posterior-superior", "space directions": np.eye(2, 3)})
    elif kind == "suffix":
        image = tmp_path / "ct.png"
        image.write_bytes(b"\x89PNG")
    elif kind == "elsewhere":
        image = tmp_path / "far.nii.gz"
        write_nifti(image, np.ones((4, 4, 4), np.uint8), np.diag([1.0, 1.0, 1.0, 1.0]))
    elif kind == "window":
        image, extra = CT, ["--image-window", "400"]
    elif kind == "truncated":
        image = tmp_path / "cut.nii.gz"
        rng = np.random.default_rng(1)
        around = np.eye(4)  # holds the target: only the voxels are bad
        around[:3, 3] = scene_mod.load(scene_path).target - [64.0, 64.0, 20.0]
        write_nifti(image, rng.integers(0, 255, (128, 128, 40)).astype(np.uint8), around)
        image.write_bytes(image.read_bytes()[: image.stat().st_size // 2])
    elif kind == "folder":
        image = tmp_path
    out = tmp_path / "v.html"
    capsys.readouterr()
    code = cli("view", str(plan_path), "--scene", str(scene_path), "--html", str(out), "--image",
               str(image), *extra)
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1 and message in err and "--image" in err
    assert not out.exists()


def test_read_image_errors_name_the_option(tmp_path):
    with pytest.raises(InputError, match="--image"):
        image_planes.read_image(tmp_path / "none.nii.gz")
    img = image_planes.read_image(CT)
    with pytest.raises(InputError, match="outside the image"):
        image_planes.orthogonal_planes(img, np.array([1e4, 0.0, 0.0]))


@pytest.mark.parametrize("step", [1, 2, 3, 4])
def test_display_surfaces_are_closed_at_coarse_steps(step):
    import trimesh

    from needle_ompl.anatomy.surface import surface_mesh

    centres = np.indices((40, 41, 37)).transpose(1, 2, 3, 0) - [19.5, 20.0, 18.0]
    ball = np.linalg.norm(centres, axis=-1) <= 15.0  # touching no border; odd and even extents
    verts, faces = surface_mesh(ball, np.diag([1.5, 1.5, 2.5, 1.0]), step)
    mesh = trimesh.Trimesh(verts, faces)
    assert mesh.is_watertight and mesh.volume > 0
    radius = np.linalg.norm((verts - [19.5 * 1.5, 20.0 * 1.5, 18.0 * 2.5]) / [1.5, 1.5, 2.5], axis=1)
    assert np.all(np.abs(radius - 15.0) <= step + 0.5)  # voxels: on the ball, within a drawn cell


def test_structure_node_names_are_safe_and_unique():
    assert meshcat_anatomy.structure_node_names(["a/b", "lung", "lung", " ", "lung"]) == [
        "a-b", "lung", "lung (2)", "structure", "lung (3)"]


class Organs:
    """An obstacle type whose drawer colours twenty structures itself."""

    def clearance(self, points):
        return np.full(len(points), 1e9)


def test_a_drawer_names_its_structures_in_the_legend_up_to_a_limit():
    base = scene_mod.load(DEFAULT)
    scene = scene_mod.Scene(base.needle, base.insertion, base.target, base.target_direction, (Organs(),),
                            base.force_model, base.bounds_low, base.bounds_high)
    rows = [(f"organ {i}", anatomy_colours.PALETTE[i % 12]) for i in range(20)]
    meshcat_scene.register_obstacle_drawer(Organs, lambda vis, ob, opacity: rows)
    try:
        _, built = static.record([], scene, options=meshcat_scene.ViewOptions(frames=0))
    finally:
        meshcat_obstacles._DRAWERS.pop(Organs)
    assert list(built.structures) == rows
    assert len(rows) > meshcat_scene.LEGEND_STRUCTURES


def test_image_window_needs_an_image(chest, tmp_path, capsys):
    capsys.readouterr()
    code = cli("view", str(chest[1]), "--html", str(tmp_path / "v.html"), "--image-window", "0,1")
    _, err = capsys.readouterr()
    assert code == 2 and "--image-window" in err and "needs --image" in err


def test_ct_slices_are_cropped_to_the_framed_box(chest):
    """Each slice keeps the pixels whose index range covers the framed box grown by the image
    margin (computed here in the image's index space), the axial one alone visible at first."""
    scene_path, plan_path = chest
    scene = scene_mod.load(scene_path)
    img = image_planes.read_image(CT)
    full = {p.name: p for p in image_planes.orthogonal_planes(img, scene.target)}
    views = colours.plan_views([(json.loads(plan_path.read_text()), str(plan_path))], spacing=1.0)
    options = meshcat_scene.ViewOptions(frames=0, planes=tuple(full.values()))
    window, built = static.record(views, scene, options=options)
    lo, hi = built.box
    margin = options.image_margin
    box = np.array(np.meshgrid(*zip(lo - margin, hi + margin, strict=True))).reshape(3, -1).T  # 8 corners
    inv = np.linalg.inv(img.affine)
    box_idx = box @ inv[:3, :3].T + inv[:3, 3]
    shape = np.array(img.data.shape)
    # a box edge on a pixel edge (the plan starts exactly on the insertion point, given in round
    # numbers) takes no extra row or column
    lo_idx, hi_idx = box_idx.min(axis=0) + 0.5, box_idx.max(axis=0) + 0.5
    for p in built.planes:
        a, b = (k for k in range(3) if k != p.axis)
        start = np.clip(np.floor(lo_idx + 1e-6), 0, shape - 1).astype(int)
        stop = np.clip(np.ceil(hi_idx - 1e-6), start + 1, shape).astype(int)
        idx = p.corners @ inv[:3, :3].T + inv[:3, 3]
        np.testing.assert_allclose(idx[:, p.axis], full[p.name].index, atol=1e-6)
        np.testing.assert_allclose(idx[:, a], [start[a] - 0.5, stop[a] - 0.5] * 2, atol=1e-6)
        np.testing.assert_allclose(idx[:, b], [start[b] - 0.5] * 2 + [stop[b] - 0.5] * 2, atol=1e-6)
        np.testing.assert_array_equal(p.pixels, full[p.name].pixels[start[a]:stop[a], start[b]:stop[b]])
        assert p.pixels.size < 0.5 * full[p.name].pixels.size  # a window, not the whole slice
        node = window.tree["meshcat"]["image"][p.name]
        np.testing.assert_allclose(world_positions(node), p.corners, atol=1e-3)
        material = unpack(node)["materials"][0]
        assert material["transparent"] and material["opacity"] == options.image_opacity < 1
        assert properties(node).get("visible", True) is (p.name == "axial")


def test_cropping_an_oblique_slice_keeps_what_the_box_covers(tmp_path):
    c, s = np.cos(0.4), np.sin(0.4)
    affine = np.eye(4)
    affine[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([0.8, -1.2, 2.5])
    data = np.random.default_rng(0).normal(40, 30, (20, 16, 12)).astype(np.float32)
    im = image_planes.Image(data, affine)
    point = (affine @ [7.2, 3.9, 8.4, 1.0])[:3]
    for plane in image_planes.orthogonal_planes(im, point):
        cut = image_planes.crop_plane(plane, point - 3.0, point + 3.0)
        rows, cols = cut.pixels.shape
        assert 0 < rows < plane.pixels.shape[0] and 0 < cols < plane.pixels.shape[1]
        # the cut's corners lie on the slice's pixel grid and its pixels are that block
        e0, e1 = plane.corners[1] - plane.corners[0], plane.corners[2] - plane.corners[0]
        uv = np.linalg.lstsq(np.column_stack([e0, e1]), (cut.corners - plane.corners[0]).T, rcond=None)[0]
        r, k = np.rint(uv[0] * plane.pixels.shape[0]), np.rint(uv[1] * plane.pixels.shape[1])
        np.testing.assert_allclose(uv[0] * plane.pixels.shape[0], r, atol=1e-6)
        np.testing.assert_array_equal(cut.pixels, plane.pixels[int(r[0]):int(r[1]), int(k[0]):int(k[2])])
        # the box around the point, seen along the normal, lies within the cut (one pixel at most
        # beyond it is kept); the point itself projects inside
        box = np.array([[x, y, z] for x in (-3, 3) for y in (-3, 3) for z in (-3, 3)], float) + point
        f0, f1 = cut.corners[1] - cut.corners[0], cut.corners[2] - cut.corners[0]
        w = np.linalg.lstsq(np.column_stack([f0, f1]), (box - cut.corners[0]).T, rcond=None)[0]
        assert np.all(w >= -1e-9) and np.all(w <= 1 + 1e-9)
        assert np.all(w.min(axis=1) * [rows, cols] < 1) and np.all((1 - w.max(axis=1)) * [rows, cols] < 1)


# --------------------------------------------------------------------------------------------
# Skin entry: the body surface, the entries, the alternatives ranked

SKIN_MARK = np.array([-80.0, 0.0, -30.0])
"""On the synthetic body's left side: entry within 50 mm of it."""


@pytest.fixture(scope="module")
def skin_scene(tmp_path_factory) -> tuple[scene_mod.Scene, list[dict]]:
    """test_skin's TotalSegmentator-style folder (a body mask, a lung, a rib under the skin, an
    aorta) as a skin-entry scene with entry within 50 mm of a mark, and three alternatives."""
    import nibabel as nib
    from test_skin import TARGET, affine, masks

    folder = tmp_path_factory.mktemp("totalseg") / "segmentations"
    folder.mkdir()
    for name, m in masks().items():
        nib.save(nib.Nifti1Image(m.astype(np.uint8), affine()), str(folder / f"{name}.nii.gz"))
    out = folder.parent / "skin.yaml"
    assert cli("scene", "from-segmentation", str(folder), "--obstacle-labels", "aorta", "--target",
               ",".join(map(str, TARGET)), "--target-direction", "1,0,1", "--entry", "skin",
               "--insertion=" + ",".join(map(str, SKIN_MARK)), "--entry-within", "50", "--out", str(out)) == 0
    scene = scene_mod.load(out)
    found = alternatives(scene, 3, 25.0, lambda sc: planning.plan(sc, "force", "rgrrt", 0.4, seed=1))
    assert len(found) == 3
    return scene, [planning.plan_to_dict(r) for r in found]


def skin_views(plans: list[dict], order=(0, 1, 2)) -> list[colours.PlanView]:
    return colours.plan_views([(plans[i], f"p{i}.json") for i in order], spacing=1.0)


def boundary_faces(body: np.ndarray, spacing: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """World midpoints (mm) of the faces between a body voxel and an outside voxel (not the
    image's border faces), on an axis-aligned grid."""
    out = []
    for a in range(3):
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        idx = np.argwhere(body[tuple(lo)] != body[tuple(hi)]).astype(float)
        idx[:, a] += 0.5
        out.append(idx * spacing + origin)
    return np.vstack(out)


@pytest.mark.slow
def test_a_skin_scene_draws_its_skin_and_its_entries_a_fixed_entry_scene_does_not(skin_scene, chest):
    scene, plans = skin_scene
    window, built = static.record(skin_views(plans), scene, options=meshcat_scene.ViewOptions(frames=0))
    tree = window.tree["meshcat"]
    assert {"/meshcat/skin/surface", "/meshcat/skin/entry_area"} <= set(built.paths)
    for part in ("surface", "entry_area"):
        material = unpack(tree["skin"][part])["materials"][0]
        assert material["transparent"] and material["opacity"] <= 0.25 and material["side"] == 2
    names = [n for n, _ in built.structures]
    assert meshcat_skin.SKIN_NAME in names and meshcat_skin.ENTRY_AREA_NAME in names
    assert "insertion" not in tree["markers"]  # the skin's reference point is no insertion site
    assert properties(tree["bounds"])["visible"] is False
    for i, v in enumerate(built.views):
        node = tree["entries"][meshcat_scene.plan_key(i, v)]
        entry = np.asarray(v.plan["entry"]["point"])
        offset = np.reshape(umsgpack.unpackb(node.transform)["matrix"], (4, 4)).T[:3, 3] / meshcat_scene.MM
        assert np.linalg.norm(offset - entry) < 0.5  # a disc on the skin at the entry
        assert unpack(node)["materials"][0]["color"] == colours.hex_colour(v.colour)
    # the fixed-entry chest scene has neither
    chest_scene, plan_path = chest
    fixed = colours.plan_views([(json.loads(plan_path.read_text()), str(plan_path))])
    window, built = static.record(fixed, scene_mod.load(chest_scene),
                                  options=meshcat_scene.ViewOptions(frames=0))
    assert "skin" not in window.tree["meshcat"] and "entries" not in window.tree["meshcat"]
    assert built.skin is None and not any("/skin" in p for p in built.paths)
    assert "insertion" in window.tree["meshcat"]["markers"]


@pytest.mark.parametrize("voxel", [1.0, meshcat_skin.SKIN_VOXEL])
def test_the_skin_mesh_lies_on_the_body_surface(skin_scene, voxel):
    from scipy.spatial import cKDTree
    from test_skin import ORIGIN, SHAPE, SPACING, masks

    scene, plans = skin_scene
    window, built = static.record(skin_views(plans), scene,
                                  options=meshcat_scene.ViewOptions(frames=0, skin_voxel=voxel))
    step = max(1, round(voxel / SPACING.min()))
    assert built.skin.step == step
    cell = step * SPACING.max()  # one voxel of the drawn grid
    parts = {k: world_positions(window.tree["meshcat"]["skin"][k]) for k in ("surface", "entry_area")}
    verts = np.vstack(list(parts.values()))
    faces = boundary_faces(masks()["body"], SPACING, ORIGIN)
    gap, _ = cKDTree(faces).query(verts)
    assert gap.max() <= (1e-3 if step == 1 else cell)  # on the voxel faces; within one drawn voxel
    # and the whole skin is drawn: every boundary face away from the image's ends is near a vertex
    z = (faces[:, 2] - ORIGIN[2]) / SPACING[2]
    inner = faces[(z > step + 0.5) & (z < SHAPE[2] - 1.5 - step)]
    cover, _ = cKDTree(verts).query(inner)
    assert cover.max() <= cell
    # the tinted patch is the admissible skin
    near, _ = cKDTree(scene.skin.points).query(parts["entry_area"])
    assert near.max() <= 2 * cell
    assert len(parts["entry_area"]) < len(parts["surface"])


def test_the_legend_lists_the_alternatives_by_rank_in_cost_order(skin_scene):
    from PIL import Image

    scene, plans = skin_scene
    costs = sorted(p["max_force"] for p in plans)
    options = meshcat_scene.ViewOptions(frames=0, show_skin=False)
    _, first = static.record(skin_views(plans), scene, options=options)
    window, built = static.record(skin_views(plans, (2, 0, 1)), scene, options=options)
    headings = [h for h, _, _ in built.legend]
    assert headings == [f"alternative {k}: {c:#.3g} mN/mm" for k, c in enumerate(costs, 1)]
    assert headings == [h for h, _, _ in first.legend]  # whatever order they came in
    assert [v.label for v in built.views] == ["alternative 1", "alternative 2", "alternative 3"]
    assert [v.plan["max_force"] for v in built.views] == costs
    assert [c for _, c, _ in built.legend] == list(colours.PLAN_COLOURS[:3])
    # the legend panel draws the plan rows top to bottom in that order, each in its colour
    hud = window.tree["Cameras"]["default"]["rotated"]["<object>"]["hud"]
    png = base64.b64decode(unpack(hud["legend"])["images"][0]["url"].split(",", 1)[1])
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    row = 44  # colours.legend_png's row height: swatch boxes at x = row/4 .. 5 row/4
    for i, colour in enumerate(colours.PLAN_COLOURS[:3]):
        assert tuple(pixels[row // 4 + 2 * row * i + row // 2, row // 4 + row // 2]) == colour
    marks = [m.label for m in built.scales["f_perp"].marks]
    assert [f"peak {c:.3g} (alternative {k})" for k, c in enumerate(costs, 1)] == marks[:3]
