"""`needle-ompl export`: Slicer markups and surface models checked against independent computations.

Independent of the code under test: f_perp by RK4 integration of dn/ds = -mu (f_c + kappa n)
backward from n(L) = F_p; the schema check transcribes the `required` lists and enums of
Slicer's markups-schema-v1.0.3.json; the legacy VTK file is parsed here (trimesh reads no
.vtk) and both models are checked as trimesh meshes against the centreline polyline.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import clirun
import numpy as np
import pytest
import trimesh

from needle_ompl import scene
from needle_ompl.anatomy import markups_points
from needle_ompl.driver import planning
from needle_ompl.export import centreline, slicer_markups
from needle_ompl.params import NONROTATING_MIN_FRACTION, ROTATING_MAX_FRACTION
from needle_ompl.path import NeedlePath

ROOT = Path(__file__).resolve().parents[1]
LPS = np.array([-1.0, -1.0, 1.0])


def run(*args, cwd=None):
    return clirun.run("export", *args, cwd=cwd)


# --------------------------------------------------------------------------------------------
# Plans


SINGLE = {"model": "single", "kappa_max": 0.02, "F_p": 120.0, "mu": 0.3, "f_c": 20.0}
DOUBLE = {"model": "double", "kappa_max": 0.02, "F_p_rot": 150.0, "F_p_norot": 80.0, "mu_rot": 0.02,
          "mu_norot": 0.25, "f_c": 45.0}


def hand_plan(model: dict = SINGLE) -> dict:
    """Three segments in heterogeneous tissue from a tilted start frame away from the origin;
    the last one (0.6 kappa_max) is duty-cycled, so a double model uses both sets there."""
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    p = NeedlePath([0.02, 0.0, 0.012], [0.3, 0.0, 2.0], [40.3, 30.0, 25.1], [-20.0, 35.0, -60.0], R)
    out = p.to_dict()
    tissue = [(0.3, 0.3, 20.0), (0.01, 0.15, 45.0), (0.02, 0.25, 8.0)]
    for seg, (mu_rot, mu_norot, f_c) in zip(out["segments"], tissue, strict=True):
        if model["model"] == "single":
            mu_norot = mu_rot
        seg.update(mu_rot=mu_rot, mu_norot=mu_norot, f_c=f_c)
    out.update(format="needle-ompl/plan", solved=True, objective="hand",
               points=p.sample(0.5).points.tolist(), force_model=dict(model),
               needle={"kappa_max": 0.02, "diameter": 0.8, "clearance": 1.0, "max_length": 200.0})
    return out


@pytest.fixture(scope="module")
def real_plan(tmp_path_factory) -> Path:
    result = planning.plan(scene.load(ROOT / "scenes" / "default.yaml"), "force", "rgrrt", 0.5, seed=1)
    assert result.solved
    path = tmp_path_factory.mktemp("plan") / "force.json"
    path.write_text(json.dumps(planning.plan_to_dict(result)))
    return path


@pytest.fixture
def hand_file(tmp_path) -> Path:
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(hand_plan()))
    return path


# --------------------------------------------------------------------------------------------
# Independent computations


def sample_s(lengths) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths of a plan's points (every segment split into ceil(l / 0.5) equal steps,
    joins once, the tip last) and the segment each belongs to (a join: the distal one)."""
    s, seg, base = [], [], 0.0
    for i, ell in enumerate(lengths):
        count = max(1, math.ceil(ell / 0.5))
        u = np.linspace(0.0, ell, count + 1)
        u = u if i == len(lengths) - 1 else u[:-1]
        s.append(base + u)
        seg.append(np.full(u.size, i))
        base += ell
    return np.concatenate(s), np.concatenate(seg)


def rk4_n(s_query, seg_query, kappa, lengths, F_p, mu, f_c, h=0.01) -> np.ndarray:
    """n(s) by RK4 on dn/ds = -mu (f_c + kappa n), integrated from n(L) = F_p towards the base."""
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    out = np.empty(len(s_query))
    n_end = F_p
    for k in range(len(lengths) - 1, -1, -1):
        def f(n, k=k):  # dn/du, u = distance back from the segment's distal end
            return mu[k] * (f_c[k] + kappa[k] * n)

        members = np.flatnonzero(seg_query == k)
        order = members[np.argsort(-s_query[members])]
        u_prev, n = 0.0, n_end
        for idx in order:
            u = bounds[k + 1] - s_query[idx]
            n = rk4_advance(f, n, u - u_prev, h)
            u_prev = u
            out[idx] = n
        n_end = rk4_advance(f, n, lengths[k] - u_prev, h)
    return out


def rk4_advance(f, n: float, span: float, h: float) -> float:
    """n after integrating dn/du = f(n) over ``span`` in RK4 steps of at most ``h``."""
    steps = max(1, math.ceil(span / h))
    dh = span / steps
    for _ in range(steps):
        k1 = f(n)
        k2 = f(n + dh / 2 * k1)
        k3 = f(n + dh / 2 * k2)
        k4 = f(n + dh * k3)
        n += dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return n


def expected_f_perp(plan: dict) -> np.ndarray:
    """f_perp = kappa n at every plan point; a double model uses the set(s) in force at the end."""
    segs = plan["segments"]
    kappa = np.array([g["curvature"] for g in segs])
    lengths = np.array([g["length"] for g in segs])
    s, seg = sample_s(lengths)
    m = plan["force_model"]
    if m["model"] == "single":
        tracks = {"rot": (m["F_p"], m["mu"])}
    else:
        k_end, kmax = kappa[-1], m["kappa_max"]
        tracks = {}
        if k_end <= ROTATING_MAX_FRACTION * kmax:
            tracks["rot"] = (m["F_p_rot"], m["mu_rot"])
        if k_end >= NONROTATING_MIN_FRACTION * kmax:
            tracks["norot"] = (m["F_p_norot"], m["mu_norot"])
    n = np.zeros(len(s))
    for track, (F_p, mu_model) in tracks.items():
        if "f_c" in segs[0]:  # the segments carry their tissue
            mu = np.array([g[f"mu_{track}"] for g in segs])
            f_c = np.array([g["f_c"] for g in segs])
        else:
            mu = np.full(len(segs), mu_model)
            f_c = np.full(len(segs), m["f_c"])
        n = np.maximum(n, rk4_n(s, seg, kappa, lengths, F_p, mu, f_c))
    return kappa[seg] * n


def polyline_distance(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distance of every point q (M, 3) to the nearest segment of the polyline p (N, 3)."""
    a, b = p[:-1], p[1:]
    ab = b - a
    len2 = np.einsum("nk,nk->n", ab, ab)
    t = np.einsum("mnk,nk->mn", q[:, None, :] - a[None], ab) / np.where(len2 > 0, len2, 1.0)
    t = np.clip(t, 0.0, 1.0)  # a zero-length segment is its point
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(q[:, None, :] - closest, axis=2).min(axis=1)


# The `required` lists and enums of Slicer's markups-schema-v1.0.3.json (transcribed by hand).
SCHEMA_REQUIRED = {"document": ["@schema", "markups"], "markup": ["type"], "controlPoint": [],
                   "measurement": [], "display": []}
SCHEMA_ENUMS = {
    "type": {"Fiducial", "Line", "Angle", "Curve", "ClosedCurve", "Plane", "ROI"},
    "coordinateSystem": {"LPS", "RAS"},
    "coordinateUnits": {"mm", "um"},
    "positionStatus": {"undefined", "preview", "defined"},
    "glyphType": {"Vertex2D", "Dash2D", "Cross2D", "ThickCross2D", "Triangle2D", "Square2D", "Circle2D",
                  "Diamond2D", "Arrow2D", "ThickArrow2D", "HookedArrow2D", "StarBurst2D", "Sphere3D",
                  "Diamond3D"},
    "snapMode": {"unconstrained", "toVisibleSurface"},
}
ACCEPTED_SCHEMA = re.compile(r".*markups-schema-v1\.[0-9]+\.[0-9]+\.json#*$")
"""vtkMRMLMarkupsJsonStorageNode's ACCEPTED_MARKUPS_SCHEMA_REGEX (matched on the lower-cased id)."""


def check_schema(doc: dict) -> None:
    for key in SCHEMA_REQUIRED["document"]:
        assert key in doc
    assert ACCEPTED_SCHEMA.match(doc["@schema"].lower())
    assert isinstance(doc["markups"], list) and doc["markups"]
    for markup in doc["markups"]:
        for key in SCHEMA_REQUIRED["markup"]:
            assert key in markup
        for key in ("type", "coordinateSystem", "coordinateUnits"):
            assert markup[key] in SCHEMA_ENUMS[key]
        for key in ("locked", "fixedNumberOfControlPoints"):
            assert isinstance(markup[key], bool)
        assert isinstance(markup["name"], str) and isinstance(markup["labelFormat"], str)
        for cp in markup["controlPoints"]:
            for key in SCHEMA_REQUIRED["controlPoint"]:
                assert key in cp
            assert len(cp["position"]) == 3 and all(isinstance(x, float) for x in cp["position"])
            assert cp["positionStatus"] in SCHEMA_ENUMS["positionStatus"]
            for key in ("id", "label", "description", "associatedNodeID"):
                assert isinstance(cp[key], str)
            for key in ("selected", "locked", "visibility"):
                assert isinstance(cp[key], bool)
        for m in markup["measurements"]:
            for key in SCHEMA_REQUIRED["measurement"]:
                assert key in m
            assert isinstance(m["name"], str) and isinstance(m["enabled"], bool)
            assert isinstance(m["units"], str)
            assert all(isinstance(v, float) for v in m["controlPointValues"])
        display = markup["display"]
        for key in SCHEMA_REQUIRED["display"]:
            assert key in display
        for key in ("glyphType", "snapMode"):
            assert display[key] in SCHEMA_ENUMS[key]
        assert 0.0 <= display["opacity"] <= 1.0
        for key in ("color", "selectedColor"):
            assert len(display[key]) == 3 and all(0.0 <= c <= 1.0 for c in display[key])
        for key in ("textScale", "glyphScale", "glyphSize", "lineThickness"):
            assert display[key] >= 0.0


def read_vtk(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Header lines, points, triangles and the point scalar of an ASCII legacy VTK POLYDATA."""
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# vtk DataFile Version") and lines[2] == "ASCII"
    assert lines[3] == "DATASET POLYDATA"
    _, n_pts, kind = lines[4].split()
    assert kind in ("float", "double")
    n_pts = int(n_pts)
    pts = np.array([[float(x) for x in ln.split()] for ln in lines[5:5 + n_pts]])
    i = 5 + n_pts
    word, n_poly, size = lines[i].split()
    assert word == "POLYGONS" and int(size) == 4 * int(n_poly)
    polys = np.array([[int(x) for x in ln.split()] for ln in lines[i + 1:i + 1 + int(n_poly)]])
    assert np.all(polys[:, 0] == 3)
    i += 1 + int(n_poly)
    assert lines[i] == f"POINT_DATA {n_pts}" and lines[i + 1].split()[:2] == ["SCALARS", "f_perp"]
    assert lines[i + 2].startswith("LOOKUP_TABLE")
    values = np.array([float(x) for x in lines[i + 3:i + 3 + n_pts]])
    return lines[:2], pts, polys[:, 1:], values


# --------------------------------------------------------------------------------------------
# Markups


def markups(path: Path) -> tuple[dict, dict, dict]:
    doc = json.loads(path.read_text())
    kinds = [m["type"] for m in doc["markups"]]
    assert kinds == ["Curve", "Fiducial"]
    return doc, doc["markups"][0], doc["markups"][1]


def positions(markup: dict) -> np.ndarray:
    return np.array([cp["position"] for cp in markup["controlPoints"]], float)


@pytest.mark.parametrize("system", ["RAS", "LPS"])
def test_markups_real_plan(real_plan, tmp_path, system):
    plan = json.loads(real_plan.read_text())
    out = tmp_path / "plan.mrk.json"
    r = run(real_plan, "--slicer", out, "--coordinate-system", system)
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and str(out) in r.stdout
    doc, curve, fid = markups(out)
    check_schema(doc)
    world = positions(curve) * (LPS if system == "LPS" else 1.0)
    pts = np.array(plan["points"])
    assert curve["coordinateSystem"] == system and curve["coordinateUnits"] == "mm"
    assert world.shape == pts.shape
    np.testing.assert_allclose(world, pts, rtol=0, atol=1e-3)
    (meas,) = [m for m in curve["measurements"] if m["name"] == "f_perp"]
    assert meas["enabled"] is True and meas["units"] == "mN/mm"
    values = np.array(meas["controlPointValues"])
    assert values.shape == (len(curve["controlPoints"]),)
    np.testing.assert_allclose(values, expected_f_perp(plan), rtol=1e-6, atol=1e-12)
    assert fid["coordinateSystem"] == system
    assert [cp["label"] for cp in fid["controlPoints"]] == ["insertion", "target"]
    ends = positions(fid) * (LPS if system == "LPS" else 1.0)
    np.testing.assert_allclose(ends, pts[[0, -1]], rtol=0, atol=1e-3)
    assert np.linalg.norm(ends[0] - np.array(plan["scene"]["insertion"])) <= 0.5 + 1e-9


@pytest.mark.parametrize("model", [SINGLE, DOUBLE], ids=["single", "double"])
def test_markups_hand_plan_heterogeneous_tissue(tmp_path, model):
    plan = hand_plan(model)
    plan_file = tmp_path / "hand.json"
    plan_file.write_text(json.dumps(plan))
    out = tmp_path / "hand.mrk.json"
    r = run(plan_file, "--slicer", out, "--coordinate-system", "lps")
    assert r.returncode == 0, r.stderr
    doc, curve, fid = markups(out)
    check_schema(doc)
    np.testing.assert_allclose(positions(curve) * LPS, np.array(plan["points"]), rtol=0, atol=1e-3)
    values = np.array(curve["measurements"][0]["controlPointValues"])
    want = expected_f_perp(plan)
    np.testing.assert_allclose(values, want, rtol=1e-6, atol=1e-12)
    assert np.count_nonzero(want == 0.0) > 10  # the straight middle segment presses on nothing
    s, _ = sample_s([g["length"] for g in plan["segments"]])
    chord = np.linalg.norm(np.diff(np.array(plan["points"]), axis=0), axis=1)
    np.testing.assert_allclose(chord, np.diff(s), rtol=0, atol=1e-5)  # s belongs to these points


def test_point_spacing_is_the_planners():
    assert centreline.POINT_SPACING == planning.POINT_SPACING


# --------------------------------------------------------------------------------------------
# Models


def check_tube(mesh: trimesh.Trimesh, pts_world: np.ndarray, radius: float, system: str) -> None:
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    length = np.linalg.norm(np.diff(pts_world, axis=0), axis=1).sum()
    assert mesh.volume == pytest.approx(math.pi * radius**2 * length, rel=0.05)
    verts = mesh.vertices * (LPS if system == "LPS" else 1.0)
    dist = polyline_distance(verts, pts_world)
    caps = dist < radius / 2
    assert caps.sum() == 2
    for end in pts_world[[0, -1]]:
        assert np.linalg.norm(verts[caps] - end, axis=1).min() < 1e-9
    np.testing.assert_allclose(dist[~caps], radius, rtol=0, atol=1e-6)


@pytest.mark.parametrize("system", ["RAS", "LPS"])
@pytest.mark.slow
def test_vtk_model(real_plan, tmp_path, system):
    plan = json.loads(real_plan.read_text())
    out = tmp_path / "needle.vtk"
    r = run(real_plan, "--slicer-model", out, "--coordinate-system", system)
    assert r.returncode == 0, r.stderr
    header, verts, faces, values = read_vtk(out)
    assert f"SPACE={system}" in header[1]
    mesh = trimesh.Trimesh(verts, faces, process=False)
    pts = np.array(plan["points"])
    check_tube(mesh, pts, plan["needle"]["diameter"] / 2, system)
    # every vertex carries f_perp of its nearest centreline point (cap centres: their end point)
    world = verts * (LPS if system == "LPS" else 1.0)
    nearest = np.argmin(np.linalg.norm(world[:, None, :] - pts[None], axis=2), axis=1)
    np.testing.assert_allclose(values, expected_f_perp(plan)[nearest], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("system", ["RAS", "LPS"])
@pytest.mark.slow
def test_stl_model(hand_file, tmp_path, system):
    plan = json.loads(hand_file.read_text())
    out = tmp_path / "needle.stl"
    r = run(hand_file, "--slicer-model", out, "--coordinate-system", system)
    assert r.returncode == 0, r.stderr
    first = out.read_text().splitlines()[0]
    assert first.startswith("solid ") and f"SPACE={system}" in first
    mesh = trimesh.load(out)
    check_tube(mesh, np.array(plan["points"]), 0.4, system)


def test_both_files_at_once(hand_file, tmp_path):
    r = run(hand_file, "--slicer", tmp_path / "a.mrk.json", "--slicer-model", tmp_path / "a.STL")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.STL", "a.mrk.json", "hand.json"]
    assert len(r.stdout.splitlines()) == 2


# --------------------------------------------------------------------------------------------
# Bad input: one line naming the file and field, exit 2, nothing on stdout, nothing written


def broken(mutate) -> dict:
    plan = hand_plan()
    mutate(plan)
    return plan


def _shift_point(plan):
    plan["points"][7][1] += 0.01


def _nan_point(plan):
    plan["points"][3][1] = float("nan")


def _nan_length(plan):
    plan["segments"][1]["length"] = float("nan")


BAD_PLANS = [
    ("{not json", "not valid JSON"),
    ([1, 2, 3], "expected a plan object"),
    (broken(lambda p: p.update(solved=False)), "solved"),
    (broken(lambda p: p.pop("solved")), "solved"),
    (broken(lambda p: p.pop("points")), "points"),
    (broken(lambda p: p.update(points=[])), "points"),
    (broken(lambda p: p.pop("segments")), "segments"),
    (broken(lambda p: p.update(segments=[])), "solved"),
    (broken(_nan_point), "points[3][1]"),
    (broken(_nan_length), "segments[1].length"),
    (broken(_shift_point), "points[7]"),
    (broken(lambda p: p["points"].pop()), "points"),
    (broken(lambda p: p.update(format="needle-ompl/path")), "format"),
    (broken(lambda p: p.pop("force_model")), "force_model"),
    (broken(lambda p: p["force_model"].update(mu=-1)), "force_model: mu"),
]


def assert_refused(r, *names):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for name in names:
        assert str(name) in lines[0], (name, lines[0])


@pytest.mark.parametrize("content,field", BAD_PLANS)
def test_bad_plans(tmp_path, content, field):
    bad = tmp_path / "bad.json"
    text = content if isinstance(content, str) else json.dumps(content)
    bad.write_text(text)
    out = tmp_path / "out"
    out.mkdir()
    r = run(bad, "--slicer", out / "x.mrk.json", "--slicer-model", out / "x.vtk")
    assert_refused(r, "bad.json", field)
    assert list(out.iterdir()) == []


def test_missing_plan_file(tmp_path):
    r = run(tmp_path / "nope.json", "--slicer", tmp_path / "x.mrk.json")
    assert_refused(r, "nope.json", "no such file")
    assert list(tmp_path.iterdir()) == []


def test_model_needs_the_needle_diameter(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(broken(lambda p: p.pop("needle"))))
    out = tmp_path / "out"
    out.mkdir()
    assert_refused(run(bad, "--slicer", out / "x.mrk.json", "--slicer-model", out / "x.stl"),
                   "bad.json", "needle.diameter")
    assert list(out.iterdir()) == []
    r = run(bad, "--slicer", out / "x.mrk.json")  # the markups alone need no needle
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("args,names", [
    (["--slicer", "{out}/x.mrk.json", "--coordinate-system", "XYZ"], ["--coordinate-system", "XYZ"]),
    (["--slicer", "{out}/../hand.json/x.mrk.json"], ["hand.json", "--slicer", "is not a folder"]),
    (["--slicer-model", "{out}/../hand.json/x.vtk"], ["hand.json", "--slicer-model", "is not a folder"]),
    (["--slicer", "{out}/x.json"], ["x.json", "--slicer", ".mrk.json"]),
    (["--slicer", "{out}/x.mrk.json", "--slicer-model", "{out}/x.obj"], ["x.obj", "--slicer-model"]),
    (["--slicer", "{out}/.mrk.json"], [".mrk.json", "--slicer"]),
    ([], ["--slicer", "--slicer-model"]),
])
def test_bad_options(hand_file, tmp_path, args, names):
    out = tmp_path / "out"
    out.mkdir()
    r = run(hand_file, *[a.format(out=out) for a in args])
    assert_refused(r, *names)
    assert list(out.iterdir()) == []


def test_refuses_to_overwrite_the_plan(tmp_path):
    plan = tmp_path / "p.mrk.json"
    plan.write_text(json.dumps(hand_plan()))
    before = plan.read_text()
    assert_refused(run(plan, "--slicer", plan), "p.mrk.json", "overwrite")
    assert plan.read_text() == before


def test_zero_length_segment_gives_one_tube_ring(tmp_path):
    p = NeedlePath([0.01, 0.0, 0.015], [0.0, 0.0, 1.0], [20.0, 0.0, 15.0])
    plan = hand_plan()
    body = p.to_dict()
    plan.update(start=body["start"], segments=body["segments"], points=p.sample(0.5).points.tolist())
    pts = np.array(plan["points"])
    assert np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) == 0.0)  # the join appears twice
    (tmp_path / "z.json").write_text(json.dumps(plan))
    r = run(tmp_path / "z.json", "--slicer", tmp_path / "z.mrk.json", "--slicer-model", tmp_path / "z.stl")
    assert r.returncode == 0, r.stderr
    check_tube(trimesh.load(tmp_path / "z.stl"), pts, 0.4, "RAS")
    curve = markups(tmp_path / "z.mrk.json")[1]
    assert len(curve["controlPoints"]) == len(pts) == len(curve["measurements"][0]["controlPointValues"])


def test_tube_refuses_a_right_angle():
    from needle_ompl.errors import InputError
    from needle_ompl.export.slicer_model import tube_mesh

    corner = np.array([[0.0, 0, 0], [0, 0, 1], [1, 0, 1]])
    with pytest.raises(InputError, match=r"points\[1\]"):
        tube_mesh(corner, 0.1)


def test_missing_output_folders_are_created(hand_file, tmp_path):
    a, b = tmp_path / "new" / "a" / "x.mrk.json", tmp_path / "new" / "b" / "x.stl"
    r = run(hand_file, "--slicer", a, "--slicer-model", b)
    assert r.returncode == 0, r.stderr
    assert a.is_file() and b.is_file()


# --------------------------------------------------------------------------------------------
# Reading the export back, and several plans in one markups file


@pytest.mark.parametrize("system", ["RAS", "LPS"])
def test_exported_points_read_back_to_the_same_ras_points(real_plan, tmp_path, system):
    pts = np.array(json.loads(real_plan.read_text())["points"])
    out = tmp_path / "plan.mrk.json"
    assert run(real_plan, "--slicer", out, "--coordinate-system", system).returncode == 0
    for ref, want in ((f"{out}#insertion", pts[0]), (f"{out}#target", pts[-1]), (f"{out}#0", pts[0]),
                      (f"{out}#1", pts[-1])):
        np.testing.assert_array_equal(markups_points.resolve(ref), want)
    insertion, target = markups_points.insertion_and_target(out)
    np.testing.assert_array_equal(insertion, pts[0])
    np.testing.assert_array_equal(target, pts[-1])


@pytest.mark.parametrize("system", ["RAS", "LPS"])
def test_one_plan_is_written_as_before(real_plan, tmp_path, system):
    out = tmp_path / "one.mrk.json"
    assert run(real_plan, "--slicer", out, "--coordinate-system", system).returncode == 0
    assert out.read_text() == slicer_markups.dumps(centreline.read(real_plan), system)


@pytest.fixture(scope="module")
def three_plans(real_plan, tmp_path_factory) -> list[Path]:
    """Three force plans of the default scene (seeds 1, 2, 3): one target, three paths."""
    folder = tmp_path_factory.mktemp("three")
    paths = [folder / "force.json"]
    paths[0].write_text(real_plan.read_text())
    sc = scene.load(ROOT / "scenes" / "default.yaml")
    for seed in (2, 3):
        result = planning.plan(sc, "force", "rgrrt", 0.5, seed=seed)
        assert result.solved
        paths.append(folder / f"force.{seed}.json")
        paths[-1].write_text(json.dumps(planning.plan_to_dict(result)))
    return paths


@pytest.mark.parametrize("system", ["RAS", "LPS"])
@pytest.mark.slow
def test_three_plans_in_one_markups_file(three_plans, tmp_path, system):
    out = tmp_path / "all.mrk.json"
    r = run(*three_plans, "--slicer", out, "--coordinate-system", system)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("wrote") == 1 and "3 plans" in r.stdout
    doc = json.loads(out.read_text())
    check_schema(doc)
    assert [m["type"] for m in doc["markups"]] == ["Curve", "Curve", "Curve", "Fiducial"]
    sign = LPS if system == "LPS" else 1.0
    plans = [json.loads(p.read_text()) for p in three_plans]
    for curve, plan, path in zip(doc["markups"][:3], plans, three_plans, strict=True):
        assert curve["name"] == path.name[:-len(".json")]  # force, force.2, force.3
        assert curve["coordinateSystem"] == system
        np.testing.assert_array_equal(positions(curve) * sign, centreline.read(path).points)
        np.testing.assert_array_equal(positions(curve) * sign, np.array(plan["points"]))
        (meas,) = curve["measurements"]
        assert meas["name"] == "f_perp" and meas["units"] == "mN/mm"
        np.testing.assert_allclose(meas["controlPointValues"], expected_f_perp(plan), rtol=1e-6, atol=1e-12)
    fid = doc["markups"][3]
    labels = [cp["label"] for cp in fid["controlPoints"]]
    assert labels == ["insertion", "insertion 2", "insertion 3", "target"]
    ends = positions(fid) * sign
    np.testing.assert_array_equal(ends[:3], [p["points"][0] for p in plans])
    for plan in plans:
        assert np.linalg.norm(ends[3] - np.array(plan["points"][-1])) <= 1e-3
        assert np.linalg.norm(ends[3] - np.array(plan["scene"]["target"])) <= 1e-6
    np.testing.assert_array_equal(markups_points.resolve(f"{out}#insertion 3"), plans[2]["points"][0])
    insertion, target = markups_points.insertion_and_target(out)
    np.testing.assert_array_equal(insertion, plans[0]["points"][0])
    np.testing.assert_array_equal(target, ends[3])


@pytest.mark.slow
def test_repeated_stems_get_distinct_curve_names(three_plans, tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "force.json").write_text(three_plans[1].read_text())
    out = tmp_path / "two.mrk.json"
    assert run(three_plans[0], other / "force.json", "--slicer", out).returncode == 0
    doc = json.loads(out.read_text())
    assert [m["name"] for m in doc["markups"][:2]] == ["force", "force (2)"]


@pytest.mark.slow
def test_several_plans_are_all_checked_before_anything_is_written(three_plans, hand_file, tmp_path):
    out = tmp_path / "out"
    r = run(*three_plans, "--slicer", out / "x.mrk.json", "--slicer-model", out / "x.vtk")
    assert_refused(r, "--slicer-model", "one PLAN.json")
    r = run(three_plans[0], hand_file, "--slicer", out / "x.mrk.json")  # another target
    assert_refused(r, "hand.json", "points", "share their target")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(broken(lambda p: p.update(solved=False))))
    assert_refused(run(*three_plans, bad, "--slicer", out / "x.mrk.json"), "bad.json", "solved")
    assert not out.exists()
    second = tmp_path / "p.mrk.json"  # a plan file with a markups name: not overwritten
    second.write_text(three_plans[1].read_text())
    assert_refused(run(three_plans[0], second, "--slicer", second), "p.mrk.json", "overwrite")
    assert second.read_text() == three_plans[1].read_text()
