"""The plugin example (examples/needle-ompl-turns): installed with pip, its scene generator and
its cost used through the CLI, the scene and the plan checked against their equations."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "needle-ompl-turns"
WEIGHT = 5.0
"""mm/rad, the example's turns.WEIGHT (its docstring's W)."""

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    """The example installed (not editable, no dependencies, offline) into a folder of its own,
    which the CLI's Python finds on PYTHONPATH; the venv itself is left as it was."""
    tmp = tmp_path_factory.mktemp("plugin")
    source = tmp / "src"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = tmp / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    r = subprocess.run([*pip, "--target", str(target), str(source)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(target),
                                                                       os.environ.get("PYTHONPATH")]))}


def cli(env, *args):
    return subprocess.run([sys.executable, "-m", "needle_ompl.cli", *map(str, args)], capture_output=True,
                          text=True, env=env)


def turns(phi) -> np.ndarray:
    d = np.diff(np.asarray(phi, float))
    return np.abs((d + math.pi) % (2.0 * math.pi) - math.pi)


def turns_cost(plan) -> float:
    """C = sum of lengths + W * sum |wrap(phi_i - phi_{i-1})| over the plan file's segments."""
    seg = plan["segments"]
    return sum(s["length"] for s in seg) + WEIGHT * float(turns([s["bend_angle"] for s in seg]).sum())


def test_the_tunnel_generator_writes_the_geometry_its_options_say(env, tmp_path):
    length, bore, wall, blockers, br = 90.0, 9.0, 3.5, 3, 2.0
    out = tmp_path / "tunnel.yaml"
    r = cli(env, "scene", "tunnel", "--seed", 7, "--length", length, "--bore", bore, "--wall-radius", wall,
            "--blockers", blockers, "--blocker-radius", br, "--out", out)
    assert r.returncode == 0, r.stderr
    scene = yaml.safe_load(out.read_text())
    assert scene["insertion"]["position"] == [0.0, 0.0, 0.0]
    assert scene["target"] == {"position": [0.0, 0.0, length], "direction": [0.0, 0.0, 1.0]}
    h = bore + 2 * wall
    assert scene["bounds"] == {"low": [-h, -h, -5.0], "high": [h, h, length + 5.0]}
    spheres = scene["obstacles"]
    assert all(s["type"] == "sphere" for s in spheres)
    walls = [s for s in spheres if s["radius"] == wall]
    inside = [s for s in spheres if s["radius"] == br]
    assert len(walls) + len(inside) == len(spheres) and len(inside) == blockers
    m, n = math.ceil(length / (2 * wall)), math.ceil(math.pi * (bore + wall) / wall)
    c = np.array([s["center"] for s in walls])
    assert c.shape == ((m + 1) * n, 3)
    assert np.allclose(np.hypot(c[:, 0], c[:, 1]), bore + wall)
    z = np.unique(np.round(c[:, 2], 9))
    assert np.allclose(z, np.linspace(0.0, length, m + 1)) and np.diff(z).max() <= 2 * wall
    for ring in z:  # neighbours in a ring no more than a diameter apart: a closed wall
        a = np.sort(np.arctan2(c[np.isclose(c[:, 2], ring), 1], c[np.isclose(c[:, 2], ring), 0]))
        gaps = np.diff(np.append(a, a[0] + 2 * math.pi))
        assert a.size == n and np.allclose(gaps, 2 * math.pi / n)
        assert 2 * (bore + wall) * math.sin(math.pi / n) <= 2 * wall
    b = np.array([s["center"] for s in inside])
    assert np.all(np.hypot(b[:, 0], b[:, 1]) <= bore / 3 + 1e-9)
    assert np.all((b[:, 2] >= 0.3 * length) & (b[:, 2] <= 0.7 * length))
    again = tmp_path / "again.yaml"
    other = tmp_path / "other.yaml"
    assert cli(env, "scene", "tunnel", "--seed", 7, "--length", length, "--bore", bore, "--wall-radius", wall,
               "--blockers", blockers, "--blocker-radius", br, "--out", again).returncode == 0
    assert again.read_text() == out.read_text()
    assert cli(env, "scene", "tunnel", "--seed", 8, "--length", length, "--bore", bore, "--wall-radius", wall,
               "--blockers", blockers, "--blocker-radius", br, "--out", other).returncode == 0
    assert yaml.safe_load(other.read_text())["obstacles"][-blockers:] != inside
    bad = cli(env, "scene", "tunnel", "--seed", 1, "--bore", 2, "--out", tmp_path / "bad.yaml")
    assert bad.returncode == 2 and "--bore" in bad.stderr and not (tmp_path / "bad.yaml").exists()


@pytest.fixture(scope="module")
def tunnel(env, tmp_path_factory) -> Path:
    """The plugin's tunnel scene, seed 1, its default options."""
    out = tmp_path_factory.mktemp("tunnel") / "tunnel.yaml"
    r = cli(env, "scene", "tunnel", "--seed", 1, "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def test_the_turns_cost_plans_through_the_cli_by_its_equation(env, tunnel, tmp_path):
    scene = tunnel
    plans = {}
    for cost in ("turns", "force"):
        out = tmp_path / f"{cost}.json"
        r = cli(env, "plan", scene, "--cost", cost, "--iterations", 10000, "--threads", 1, "--seed", 0,
                "--no-refine", "--out", out)
        assert r.returncode == 0, r.stderr
        plans[cost] = json.loads(out.read_text())
    plan = plans["turns"]
    assert plan["solved"] and plan["objective"] == "turns" and plan["refine"] is False
    # the search's own cost-to-come of the plan is the equation on the plan file's segments
    assert plan["cost"] == pytest.approx(turns_cost(plan), rel=1e-9)
    assert plan["length"] == pytest.approx(sum(s["length"] for s in plan["segments"]), rel=1e-12)
    costs = [e["cost"] for e in plan["trace"]]
    assert costs[-1] == plan["cost"] and all(b < a for a, b in zip(costs, costs[1:], strict=False))
    for e in plan["trace"][1:]:  # each plan was found under the c_max the one before set
        assert e["cost"] <= e["c_max"] * (1 + 1e-12)
    # charged for turning, the plan turns no more than the force plan, and costs no more by its equation
    assert turns([s["bend_angle"] for s in plan["segments"]]).sum() <= turns(
        [s["bend_angle"] for s in plans["force"]["segments"]]).sum()
    assert plan["cost"] <= turns_cost(plans["force"])


def test_a_plugin_cost_needs_rgrrt(env, tunnel):
    scene = tunnel
    r = cli(env, "plan", scene, "--cost", "turns", "--planner", "ompl-rrt", "--time", 1)
    assert r.returncode == 2 and "rgrrt" in r.stderr and r.stdout == ""
    r = cli(env, "plan", scene, "--cost", "nonesuch", "--iterations", 10)
    assert r.returncode == 2 and "turns" in r.stderr and "nonesuch" in r.stderr
