"""The meshcat scene builder, recorder and static HTML, without a browser."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from needle_ompl import scene as scene_mod
from needle_ompl.driver import planning
from needle_ompl.errors import InputError
from needle_ompl.viz import colours, meshcat_obstacles, meshcat_scene, page, shapes, static
from needle_ompl.world.obstacles import Sphere

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"


@pytest.fixture(scope="module")
def plans() -> list[dict]:
    """Plans the planner writes for the default scene: force and length objectives."""
    scene = scene_mod.load(DEFAULT)
    out = []
    for cost in ("force", "length"):
        result = planning.plan(scene, cost, "rgrrt", 0.6, seed=1)
        assert result.solved
        out.append(planning.plan_to_dict(result))
    return out


@pytest.fixture(scope="module")
def views(plans) -> list[colours.PlanView]:
    return colours.plan_views([(p, f"{p['objective']}.json") for p in plans], spacing=1.0)


def cli(capsys, *args: str) -> tuple[int, str, str]:
    """Run ``needle-ompl ARGS`` in this process: (exit code, stdout, stderr)."""
    from needle_ompl.cli import main

    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_tube_mesh_is_a_tube_of_the_given_radius():
    s = np.linspace(0, 50, 40)
    pts = np.column_stack([20 * np.sin(s / 20), np.zeros_like(s), 20 * (1 - np.cos(s / 20))])
    verts, faces, col = meshcat_scene.tube_mesh(pts, 1.5, np.ones((40, 3)), sides=10)
    assert verts.shape == (400, 3) and verts.dtype == np.float32
    assert faces.shape == (2 * 39 * 10, 3) and faces.max() == 399 and faces.dtype == np.uint32
    assert col.shape == verts.shape
    dist = np.linalg.norm(verts.reshape(40, 10, 3) - pts[:, None, :], axis=2)
    np.testing.assert_allclose(dist, 1.5, rtol=1e-5)


def test_plan_view_fields_and_follow_the_leader_frames(views):
    v = views[0]
    assert v.label == "force" and views[1].label == "length"
    assert v.points.shape == (v.s.size, 3) and np.all(np.diff(v.s) <= 1.0 + 1e-9)
    assert np.isclose(v.peak.cost, v.plan["max_force"], rtol=1e-9)
    frames = colours.insertion_frames(v, 12)
    depths = [f.depth for f in frames]
    assert np.all(np.diff(depths) > 0) and np.isclose(depths[-1], v.length)
    for f in frames:  # the shape at depth d is the prefix of the final centreline
        np.testing.assert_allclose(f.points[-1], v.point_at(f.depth), atol=0.05)
    last = colours.insertion_frames(v, 12, spacing=1.0)[-1]  # sampled every 1 mm, as the view
    assert last.depth == frames[-1].depth
    common, i, j = np.intersect1d(np.round(last.s, 9), np.round(v.s, 9), return_indices=True)
    assert common.size > 10  # the last frame is the final shape
    np.testing.assert_allclose(last.f_perp[i], v.f_perp[j], rtol=1e-9)
    np.testing.assert_allclose(last.n[0], v.n[0], rtol=1e-12)
    scale = colours.colour_scale("f_perp", views, [frames])
    assert scale.vmax >= max(f.f_perp.max() for f in frames) and scale.vmax >= v.peak.cost
    labels = [m.label for m in scale.marks]
    assert any(lab.startswith("f_shear") for lab in labels) and any("peak" in lab for lab in labels)


def test_embedded_colormaps_match_matplotlib():
    from matplotlib import colormaps

    t = np.linspace(0, 1, 513)
    for name in ("viridis", "inferno", "magma", "plasma", "cividis"):
        err = np.abs(colours.colormap(name)(t) - colormaps[name](t)[:, :3]).max()
        assert err < 6 / 255, name


def test_recorded_scene_has_every_object_and_the_sentinel_last(views):
    scene = scene_mod.load(DEFAULT)
    window, built = static.record(views, scene, options=meshcat_scene.ViewOptions(frames=10))
    cmds = list(page.commands(window.tree))
    paths = {p for _, p, _ in cmds}
    keys = [meshcat_scene.plan_key(i, v) for i, v in enumerate(views)]
    expected = {f"/meshcat/obstacles/{i:03d}_sphere" for i in range(len(scene.obstacles))}
    expected |= {"/meshcat/markers/insertion", "/meshcat/markers/target", "/meshcat/bounds",
                 f"{meshcat_scene.HUD}/colourbar_f_perp", f"{meshcat_scene.HUD}/colourbar_n",
                 f"{meshcat_scene.HUD}/legend"}
    for k in keys:
        expected |= {f"/meshcat/plans/{k}/f_perp", f"/meshcat/plans/{k}/n", f"/meshcat/plans/{k}/collar",
                     f"/meshcat/insertion/{k}/009"}
    assert expected <= paths
    assert expected <= set(built.paths)
    assert cmds[-1][:2] == ("set_object", meshcat_scene.SENTINEL)
    kinds = [c for c, _, _ in cmds]
    assert kinds.count("set_animation") == 1 and kinds.count("set_control") == 1
    assert built.animation_seconds > 0


def test_static_html_for_fifty_spheres_and_two_plans_is_small(views, tmp_path):
    rng = np.random.default_rng(0)
    base = scene_mod.load(DEFAULT)
    spheres = tuple(Sphere(np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(10, 110)]),
                           float(rng.uniform(2, 5))) for _ in range(50))
    scene = scene_mod.Scene(base.needle, base.insertion, base.target, base.target_direction, spheres,
                            base.force_model, base.bounds_low, base.bounds_high)
    out = tmp_path / "fifty.html"
    size, built = static.write_html(out, views, scene)
    assert out.stat().st_size == size < 5_000_000
    text = out.read_text()
    assert "var viewer = new MeshCat.Viewer" in text and "handle_command_bytearray" in text
    assert sum(p.startswith("/meshcat/obstacles/") for p in built.paths) == 50
    assert [p.name for p in tmp_path.iterdir()] == ["fifty.html"]  # no temporary left behind


class Blob:
    """A mesh obstacle of a kind the package does not know: its shape only via ``mesh()``."""

    def __init__(self) -> None:
        import trimesh

        self._mesh = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
        self._mesh.apply_translation([20.0, 0.0, 60.0])

    def clearance(self, points):
        return np.full(len(points), 1e9)

    def mesh(self):
        return self._mesh


class DictBall:
    """An unregistered type whose shape is only in its scene-file form."""

    def clearance(self, points):
        return np.full(len(points), 1e9)

    def to_dict(self):
        return {"type": "sphere", "center": [-20.0, 0.0, 40.0], "radius": 3.0}


class MeshWorldObstacle:
    """An obstacle bringing its own triangle-mesh collision world (as segmentations do)."""

    def world(self):
        import trimesh

        from needle_ompl.anatomy.mesh_world import MeshWorld

        ball = trimesh.creation.icosphere(subdivisions=1, radius=4.0)
        return MeshWorld(np.asarray(ball.vertices), np.asarray(ball.faces), ball.contains)


def test_obstacle_shapes_are_found_generically():
    blob = shapes.obstacle_shape(Blob())
    assert isinstance(blob, shapes.Mesh) and blob.faces.shape == (320, 3)
    np.testing.assert_allclose(blob.extent().mean(axis=0), [20, 0, 60], atol=1e-9)
    ball = shapes.obstacle_shape(DictBall())
    assert isinstance(ball, shapes.Ball) and ball.radius == 3.0
    assert isinstance(shapes.obstacle_shape(Sphere(np.zeros(3), 2.0)), shapes.Ball)
    assert shapes.obstacle_shape(object()) is None
    walled = shapes.obstacle_shape(MeshWorldObstacle())
    assert isinstance(walled, shapes.Mesh) and len(walled.faces) == 80
    bad = type("Bad", (), {"vertices": np.zeros((3, 3)), "faces": np.array([[0, 1, 7]])})()
    assert shapes.obstacle_shape(bad) is None


def test_obstacle_drawers_generic_and_registered_per_type(views):
    import umsgpack

    base = scene_mod.load(DEFAULT)
    scene = scene_mod.Scene(base.needle, base.insertion, base.target, base.target_direction,
                            (Blob(), DictBall(), object()), base.force_model, base.bounds_low,
                            base.bounds_high)
    window, built = static.record(views[:1], scene, options=meshcat_scene.ViewOptions(frames=0))
    obstacles = window.tree["meshcat"]["obstacles"]
    obj = umsgpack.unpackb(obstacles["000_blob"].object)["object"]
    assert obj["geometries"][0]["type"] == "BufferGeometry"
    assert len(obj["geometries"][0]["data"]["index"]["array"].data) == 4 * 3 * 320  # uint32
    assert obj["materials"][0]["transparent"] is True and obj["materials"][0]["opacity"] < 1
    ball = umsgpack.unpackb(obstacles["001_dictball"].object)["object"]
    assert ball["geometries"][0]["type"] == "SphereGeometry"
    assert ball["geometries"][0]["radius"] == pytest.approx(3e-3)  # metres inside meshcat
    assert not any("002_object" in p for p in built.paths)  # no drawable shape: skipped

    calls = []
    meshcat_scene.register_obstacle_drawer(Blob, lambda vis, ob, opacity: calls.append(ob))
    try:
        static.record(views[:1], scene, options=meshcat_scene.ViewOptions(frames=0))
    finally:
        meshcat_obstacles._DRAWERS.pop(Blob)
    assert len(calls) == 1


def test_search_tree_is_drawn_when_the_plan_has_one(plans):
    plan = dict(plans[0], tree=[[[0, 0, 0], [0, 5, 10]], [[0, 5, 10], [3, 3, 20]]])
    view = colours.plan_view(plan, "tree.json")
    assert view.tree.shape == (2, 2, 3)
    window, built = static.record([view], options=meshcat_scene.ViewOptions(frames=0))
    key = meshcat_scene.plan_key(0, view)
    assert f"/meshcat/tree/{key}" in built.paths
    _, hidden = static.record([view], options=meshcat_scene.ViewOptions(frames=0, show_tree=False))
    assert f"/meshcat/tree/{key}" not in hidden.paths
    with pytest.raises(InputError, match="tree"):
        colours.plan_view(dict(plans[0], tree=[[1, 2, 3, 4]]), "bad.json")


def test_scene_from_the_plan_alone(plans, tmp_path, capsys):
    plan = dict(plans[0], scene=dict(plans[0]["scene"], source="gone.yaml"))
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    assert colours.scene_for_plan(plan, path) is None
    code, out, err = cli(capsys, "view", str(path), "--html", str(tmp_path / "v.html"), "--frames", "5")
    assert code == 0, err
    assert (tmp_path / "v.html").stat().st_size > 500_000
    assert out.startswith("wrote ")


@pytest.mark.parametrize("content,field", [
    (None, "no such file"),
    ("{not json", "not valid JSON"),
    (json.dumps({"format": "needle-ompl/plan", "version": 1, "solved": False, "segments": []}), "solved"),
    (json.dumps([1, 2]), "expected a plan object"),
])
def test_bad_plans_are_one_line_errors(tmp_path, capsys, content, field):
    path = tmp_path / "plan.json"
    if content is not None:
        path.write_text(content)
    for cmd in (["view", str(path), "--html", str(tmp_path / "o.html")],
                ["plot", str(path), "--out", str(tmp_path / "figs")]):
        code, out, err = cli(capsys, *cmd)
        assert code == 2 and out == ""
        assert len(err.strip().splitlines()) == 1 and field in err
    assert not (tmp_path / "o.html").exists()


def test_html_into_a_missing_directory_creates_it_but_not_under_a_file(plans, tmp_path, capsys):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plans[0]))
    code, out, err = cli(capsys, "view", str(path), "--html", str(tmp_path / "new" / "dir" / "o.html"))
    assert code == 0, err
    assert (tmp_path / "new" / "dir" / "o.html").is_file()
    code, out, err = cli(capsys, "view", str(path), "--html", str(path / "o.html"))
    assert code == 2 and "--html" in err and "is not a folder" in err and out == ""
