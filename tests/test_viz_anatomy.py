"""The viewer on real anatomy: structures in their colours, the legend, the camera on the
needle's corridor and CT slices through the target (slicerio's chest CT and segmentation)."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np
import pytest
import slicerio
import umsgpack

from needle_ompl import planning
from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.anatomy.reading import read_segmentation
from needle_ompl.errors import InputError
from needle_ompl.viz import anatomy_colours, colours, image_planes, meshcat_anatomy, meshcat_scene, static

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
    result = planning.plan(scene_mod.load(path), "force", "rgrrt", 0.5, seed=1)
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
    for p in planes:
        assert f"/meshcat/image/{p.name}" in built.paths
        obj = unpack(window.tree["meshcat"]["image"][p.name])
        attrs = obj["geometries"][0]["data"]["attributes"]
        pos = np.frombuffer(attrs["position"]["array"].data, np.float32).reshape(-1, 3) / meshcat_scene.MM
        np.testing.assert_allclose(pos, p.corners, atol=1e-3)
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
    planes = image_planes.orthogonal_planes(image_planes.read_image(CT), scene_mod.load(scene_path).target,
                                            (-1000.0, 400.0))
    pngs = sum(len(image_planes.plane_png(p)) for p in planes)  # data URLs in base64 commands: ~16/9 of it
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
        meshcat_scene._DRAWERS.pop(Organs)
    assert list(built.structures) == rows
    assert len(rows) > meshcat_scene.LEGEND_STRUCTURES


def test_image_window_needs_an_image(chest, tmp_path, capsys):
    capsys.readouterr()
    code = cli("view", str(chest[1]), "--html", str(tmp_path / "v.html"), "--image-window", "0,1")
    _, err = capsys.readouterr()
    assert code == 2 and "--image-window" in err and "needs --image" in err
