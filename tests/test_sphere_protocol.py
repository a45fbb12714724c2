"""The sphere protocol's open choices: scenes follow them, and plans honour them.

Scenes are checked against analytic geometry (the trivial path rebuilt from its control,
sphere distances); plans with tests/plancheck.py (RK4 centreline, entry cone, arrival).
"""

from __future__ import annotations

import json

import clirun
import numpy as np
import pytest
import yaml
from plancheck import check_plan

from needle_ompl.driver import planning
from needle_ompl.errors import InputError
from needle_ompl.geometry import arc_points
from needle_ompl.scenes.random_spheres import SphereProtocol, random_spheres_scene
from needle_ompl.studies.experiments import Study, run_study

VARIANTS = [SphereProtocol(), SphereProtocol(insertion_cone=0.2), SphereProtocol(target_direction="free"),
            SphereProtocol(trivial="line"), SphereProtocol(width=60.0), SphereProtocol(depth=80.0)]


def trivial(protocol: SphereProtocol) -> np.ndarray:
    kappa, phi = (0.005, 0.6) if protocol.trivial == "arc" else (0.0, 0.0)
    return arc_points(np.zeros(3), np.eye(3), kappa, phi, np.linspace(0.0, protocol.depth, 2001))[0]


@pytest.mark.parametrize("protocol", VARIANTS, ids=lambda p: str(p.changes()))
def test_scenes_follow_the_protocol(protocol):
    path = trivial(protocol)
    for seed in range(8):
        scene = random_spheres_scene(seed, protocol=protocol)
        r = scene.needle.tube_radius
        half = protocol.width / 2
        np.testing.assert_allclose(scene.bounds_low, [-half, -half, -5.0])
        np.testing.assert_allclose(scene.bounds_high, [half, half, 135.0 * protocol.depth / 118.0])
        np.testing.assert_allclose(scene.target, path[-1], atol=1e-6)
        if protocol.target_direction == "free":
            assert scene.target_direction is None and "direction" not in scene.to_dict()["target"]
        else:
            tangent = path[-1] - path[-2]
            np.testing.assert_allclose(scene.target_direction, tangent / np.linalg.norm(tangent), atol=1e-3)
        if protocol.insertion_cone is None:
            assert scene.insertion_direction is None
        else:
            np.testing.assert_allclose(scene.insertion_direction, [0, 0, 1])
            assert scene.insertion_max_angle == protocol.insertion_cone
        spheres = scene.obstacles
        assert len(spheres) >= 4
        for s in spheres:
            assert np.all(s.center >= scene.bounds_low) and np.all(s.center <= scene.bounds_high)
            assert 2.0 <= s.radius <= 10.0
            assert np.linalg.norm(s.center) - s.radius > r
            assert np.linalg.norm(s.center - scene.target) - s.radius > r
        gaps = [np.min(np.linalg.norm(path - s.center, axis=1)) - s.radius for s in spheres]
        assert min(gaps) <= r + 0.01  # the trivial solution is blocked ...
        if len(spheres) > 4:  # ... by the last sphere, after every earlier one left it free
            assert gaps[-1] <= r + 0.01 and min(gaps[:-1]) > r - 0.01


@pytest.mark.parametrize(("protocol", "planner"), [
    (SphereProtocol(target_direction="free"), "rgrrt"),
    (SphereProtocol(target_direction="free"), "ompl-rrt"),
    (SphereProtocol(insertion_cone=0.15), "rgrrt"),
    (SphereProtocol(trivial="line", depth=90.0), "rgrrt"),
])
@pytest.mark.slow
def test_plans_honour_the_protocol(protocol, planner):
    solved = 0
    for seed in (2, 3, 5):
        scene = random_spheres_scene(seed, protocol=protocol)
        result = planning.plan(scene, "force", planner, 1.0, seed)
        if not result.solved:
            continue
        solved += 1
        check_plan(planning.plan_to_dict(result), scene.to_dict())
    assert solved >= 2


def test_a_free_arrival_lowers_the_force_the_fixed_pose_needs():
    fixed = random_spheres_scene(2)
    free = random_spheres_scene(2, protocol=SphereProtocol(target_direction="free"))
    cost = {name: planning.plan(s, "force", "rgrrt", 1.0, 2).trace[-1].max_force
            for name, s in (("fixed", fixed), ("free", free))}
    assert cost["free"] < cost["fixed"]  # any plan of the fixed pose is admissible for the free one


def test_scene_command_writes_the_protocol_and_rejects_bad_choices(tmp_path):
    out = tmp_path / "s.yaml"
    r = clirun.run("scene", "random-spheres", "--seed", "4", "--insertion-cone", "0.2",
                   "--target-direction", "free", "--trivial", "line", "--out", out)
    assert r.returncode == 0, r.stderr
    obj = yaml.safe_load(out.read_text())
    assert obj["insertion"]["direction"] == [0.0, 0.0, 1.0] and obj["insertion"]["max_angle"] == 0.2
    assert "direction" not in obj["target"]
    assert obj["target"]["position"] == pytest.approx([0.0, 0.0, 118.0])
    for bad, flag in ((["--width", "30"], "--width"), (["--insertion-cone", "2"], "--insertion-cone"),
                      (["--depth", "nan"], "--depth")):
        r = clirun.run("scene", "random-spheres", "--seed", "4", *bad, "--out", tmp_path / "x.yaml")
        assert r.returncode == 2 and r.stdout == ""
        assert flag in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "x.yaml").exists()


@pytest.mark.slow
def test_a_study_records_its_protocol_and_resume_checks_it(tmp_path):
    cone = SphereProtocol(insertion_cone=0.3)
    study = Study("spheres", 1, 0.2, seed=3, protocol=cone.changes())
    records = run_study(study, tmp_path, workers=1, progress=False)
    assert len(records) == 2
    assert json.loads((tmp_path / "study.json").read_text())["protocol"] == {"insertion_cone": 0.3}
    scene = random_spheres_scene(3, protocol=cone)
    for rec in records:
        if rec["solved"]:
            plan = {**rec, "points": None}
            start = np.array(plan["start"]["rotation"], float)[:, 2]
            assert np.degrees(np.arccos(start[2])) <= np.degrees(0.3) + 0.1
    assert scene.insertion_max_angle == 0.3
    with pytest.raises(InputError, match="protocol"):
        run_study(Study("spheres", 1, 0.2, seed=3), tmp_path, resume=True, workers=1, progress=False)
