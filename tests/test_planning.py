"""Planning end to end, validated independently of the planner (tests/plancheck.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import clirun
import numpy as np
import pytest
import yaml
from plancheck import check_plan

from needle_ompl import scene as scene_mod
from needle_ompl.driver import planning
from needle_ompl.scenes.random_spheres import random_spheres_scene

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"
CLI = [sys.executable, "-m", "needle_ompl.cli"]


def cli(*args):
    return clirun.run(*args)


def plan_dict(scene, objective="force", seed=3, iterations=20_000):
    """An RG-RRT plan from a budget in iterations: the same plan on a loaded machine."""
    return planning.plan_to_dict(planning.plan(scene, objective, "rgrrt", seed=seed, iterations=iterations))


@pytest.mark.parametrize("objective", ["force", "length"])
def test_default_scene_plans_meet_the_contract(objective):
    scene = scene_mod.load(DEFAULT)
    plan = plan_dict(scene, objective)
    check_plan(plan, scene.to_dict())
    times = [e["time"] for e in plan["trace"]]
    assert times == sorted(times)
    key = "max_force" if objective == "force" else "length"
    values = [e[key] for e in plan["trace"]]
    assert all(b < a for a, b in zip(values, values[1:], strict=False))
    for e in plan["trace"]:
        if e["c_max"] is not None:
            assert e[key] <= e["c_max"] * (1 + 1e-12)
    assert plan["trace"][-1][key] == pytest.approx(plan["max_force" if objective == "force" else "length"])


@pytest.mark.parametrize("seed", [0, 2, 5])
@pytest.mark.slow
def test_random_sphere_scenes(seed):
    scene = random_spheres_scene(seed)
    plan = plan_dict(scene, "force", seed=seed)
    assert plan["solved"]
    check_plan(plan, scene.to_dict())


@pytest.mark.parametrize("planner", ["ompl-rrt", "ompl-est", "ompl-kpiece"])
@pytest.mark.slow
def test_ompl_planners_meet_the_contract(planner, tmp_path):
    # a process of its own: OMPL's random generator takes one seed per process
    r = subprocess.run([*CLI, "plan", str(DEFAULT), "--planner", planner, "--time", "3", "--seed", "1",
                        "--out", str(tmp_path / "p.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    check_plan(plan, scene_mod.load(DEFAULT).to_dict())


def test_force_and_length_planners_share_the_first_solution():
    scene = scene_mod.load(DEFAULT)
    a = planning.plan(scene, "force", "rgrrt", 0.5, seed=11)
    b = planning.plan(scene, "length", "rgrrt", 0.5, seed=11)
    assert a.stats["first_solution"] == b.stats["first_solution"]  # as the search found it
    assert a.trace[0].sampled_cost == a.stats["first_solution"]["max_force"]
    assert b.trace[0].sampled_cost == b.stats["first_solution"]["length"]


@pytest.mark.slow
def test_same_seed_same_plan(tmp_path):
    outs = []
    for i in range(2):
        r = cli("plan", DEFAULT, "--time", 1, "--seed", 7, "--threads", 1, "--out", tmp_path / f"p{i}.json")
        assert r.returncode == 0, r.stderr
        outs.append(json.loads((tmp_path / f"p{i}.json").read_text()))
    # the time budget cuts the search at a slightly different point each run; the plans of one
    # tree found at a common improvement index are identical (with several trees sharing c_max
    # by the clock only a budget in iterations gives one plan: tests/test_tree_pool.py)
    # (but the last of the shorter run, whose refinement the budget may have cut short)
    n = min(len(outs[0]["trace"]), len(outs[1]["trace"])) - 1
    assert n >= 1
    for e0, e1 in zip(outs[0]["trace"][:n], outs[1]["trace"][:n], strict=True):
        assert e0["max_force"] == e1["max_force"] and e0["length"] == e1["length"]
    scene = scene_mod.load(DEFAULT)
    a = planning.plan(scene, "force", "rgrrt", seed=5, iterations=30_000)  # a budget in iterations:
    b = planning.plan(scene, "force", "rgrrt", seed=5, iterations=30_000)  # the whole run is one
    assert len(a.trace) >= 2
    assert [e.max_force for e in a.trace] == [e.max_force for e in b.trace]
    assert np.array_equal(a.path.curvature, b.path.curvature)


def blocked_scene(tmp_path):
    """The target sits 2 mm in front of a ball that every backward arc must enter."""
    sc = yaml.safe_load(DEFAULT.read_text())
    sc["target"] = {"position": [0.0, 0.0, 100.0], "direction": [0.0, 0.0, 1.0]}
    sc["obstacles"] = [{"type": "sphere", "center": [0.0, 0.0, 90.0], "radius": 8.0}]
    path = tmp_path / "blocked.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


def test_unsolved_run_writes_unsolved_plan_and_distinct_exit(tmp_path):
    r = cli("plan", blocked_scene(tmp_path), "--time", 0.5, "--out", tmp_path / "p.json")
    assert r.returncode == 3
    plan = json.loads((tmp_path / "p.json").read_text())
    assert plan["solved"] is False and plan["segments"] == []


def _scene_with(tmp_path, **changes):
    sc = yaml.safe_load(DEFAULT.read_text())
    for key, value in changes.items():
        node = sc
        parts = key.split(".")
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


@pytest.mark.parametrize("changes,field", [
    ({"target.position": [3.0, -1.0, 45.0]}, "target.position"),
    ({"target.position": [3.0, -1.0, 52.5]}, "target.position"),
    ({"insertion.position": [3.0, -1.0, 42.0]}, "insertion.position"),
    ({"target.direction": [0.0, 0.0, 0.0]}, "target.direction"),
    ({"needle.kappa_max": 0.0}, "needle.kappa_max"),
    ({"needle.kappa_max": -0.01}, "needle.kappa_max"),
    ({"needle.colour": "red"}, "needle.colour"),
    ({"obstacles": [{"type": "cube", "center": [0, 0, 50], "radius": 1}]}, "obstacles[0].type"),
    ({"obstacles": [{"type": "sphere", "center": [0, 0, 50], "radius": -1}]}, "obstacles[0].radius"),
    ({"target.position": [0.0, 0.0, float("nan")]}, "target.position[2]"),
    ({"force_model": "nonsense"}, "force_model"),
    ({"needle.max_length": 50.0}, "needle.max_length"),
])
def test_invalid_scenes_are_rejected_with_one_line(tmp_path, changes, field):
    r = cli("plan", _scene_with(tmp_path, **changes), "--time", 0.2, "--out", tmp_path / "p.json")
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "bad.yaml" in lines[0]
    assert not (tmp_path / "p.json").exists()


def test_missing_and_malformed_scene_files(tmp_path):
    r = cli("plan", tmp_path / "none.yaml")
    assert r.returncode == 2 and "none.yaml" in r.stderr and r.stdout == ""
    (tmp_path / "m.yaml").write_text("needle: [unclosed\n")
    r = cli("plan", tmp_path / "m.yaml")
    assert r.returncode == 2 and "m.yaml" in r.stderr


def test_force_command_reads_a_plan(tmp_path):
    out = tmp_path / "p.json"
    assert cli("plan", DEFAULT, "--time", 0.5, "--out", out).returncode == 0
    r = cli("force", out, "--json")
    assert r.returncode == 0, r.stderr
    plan = json.loads(out.read_text())
    assert json.loads(r.stdout)["cost"] == pytest.approx(plan["max_force"], rel=1e-12)
    assert np.isfinite(plan["insertion_force"])


def test_plan_can_carry_its_search_tree(tmp_path):
    out = tmp_path / "tree.json"
    r = cli("plan", DEFAULT, "--time", "0.5", "--tree", "--out", out)
    assert r.returncode == 0, r.stderr
    plan = json.loads(out.read_text())
    edges = np.array(plan["tree"])
    nodes = plan["stats"]["trees"][0]["nodes"] if plan["stats"]["threads"] > 1 else plan["stats"]["nodes"]
    assert edges.ndim == 3 and edges.shape[1:] == (2, 3) and len(edges) == nodes - 1  # tree 0's
    # every edge is a chord of a backward arc of at most the extension step, except the exact
    # connections to the insertion site; the tree is rooted at the target
    lengths = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    at_insertion = np.linalg.norm(edges[:, 1] - np.zeros(3), axis=1) < 1e-3
    assert lengths[~at_insertion].max() <= 10.0 + 2e-3  # coordinates are rounded to 1 um
    assert np.any(np.linalg.norm(edges[:, 0] - plan["scene"]["target"], axis=1) < 1e-3)
