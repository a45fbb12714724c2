"""Insertion patches: plans start anywhere admissible on a disc of the body surface."""

from __future__ import annotations

import math

import numpy as np
import pytest
from plancheck import rk4_centreline

from needle_ompl import scene as scene_mod
from needle_ompl.driver.planning import plan, plan_to_dict
from needle_ompl.errors import InputError
from needle_ompl.regions.insertion import InsertionRegion

BLOCKER = (np.array([0.0, 0.0, 14.0]), 9.0)
MAX_ANGLE = 0.35
PATCH = 25.0


def patch_scene(**insertion) -> dict:
    ins = {"position": [0.0, 0.0, 0.0], "direction": [0.0, 0.0, 1.0], "max_angle": MAX_ANGLE,
           "radius": PATCH, "tolerance": 0.5}
    ins.update(insertion)
    return {
        "needle": {"kappa_max": 0.02, "diameter": 1.0, "clearance": 1.0, "max_length": 200.0},
        "insertion": ins,
        "target": {"position": [4.0, 2.0, 100.0], "direction": [0.0, 0.0, 1.0]},
        "obstacles": [{"type": "sphere", "center": BLOCKER[0].tolist(), "radius": BLOCKER[1]},
                      {"type": "sphere", "center": [0.0, 0.0, 60.0], "radius": 5.0}],
        "bounds": {"low": [-60.0, -60.0, -10.0], "high": [60.0, 60.0, 130.0]},
    }


@pytest.mark.parametrize("planner, budget", [("rgrrt", 1.5), ("ompl-rrt", 8.0)])
@pytest.mark.slow
def test_plan_enters_on_the_patch_away_from_a_blocked_centre(planner, budget):
    # the blocker sits over the patch centre, so no admissible entry there: the plan must use
    # the rest of the disc
    raw = patch_scene()
    scene = scene_mod.from_dict(raw, "patch")
    result = plan(scene, "force", planner, budget, seed=2)
    assert result.solved
    body = plan_to_dict(result)
    dense, _ = rk4_centreline(body)
    base = dense[0]
    assert abs(base[2]) <= 0.5 + 1e-9  # on the surface plane (within tolerance)
    assert math.hypot(base[0], base[1]) <= PATCH + 0.5
    assert np.linalg.norm(base - raw["insertion"]["position"]) > 3.0  # not through the blocker
    # entry angle to the normal
    t0 = (dense[1] - dense[0]) / np.linalg.norm(dense[1] - dense[0])
    assert math.acos(min(1.0, float(t0[2]))) <= MAX_ANGLE + 1e-3
    # never outside the body, always clear of both balls, ends at the target
    assert dense[:, 2].min() >= -1e-6
    for ob in raw["obstacles"]:
        gap = np.linalg.norm(dense - np.array(ob["center"]), axis=1) - ob["radius"]
        assert gap.min() >= 1.5 - 0.01
    assert np.linalg.norm(dense[-1] - raw["target"]["position"]) <= 1e-5


def test_region_geometry():
    r = InsertionRegion(np.zeros(3), 0.5, np.array([0.0, 0.0, 1.0]), 0.4, 10.0)
    # the backward tangent line from (3, 4, 50) along -z meets the plane at (3, 4, 0)
    np.testing.assert_allclose(r.aim(np.array([3.0, 4.0, 50.0]), np.eye(3)), [3.0, 4.0, 0.0], atol=1e-12)
    # far off the disc it is clamped to the rim, in the same direction
    np.testing.assert_allclose(r.aim(np.array([30.0, 40.0, 50.0]), np.eye(3)), [6.0, 8.0, 0.0], atol=1e-12)
    # a tip pointing out of the body has no aim
    flip = np.diag([1.0, -1.0, -1.0])
    assert r.aim(np.array([0.0, 0.0, 50.0]), flip) is None
    assert r.distance(np.array([13.0, 0.0, 4.0])) == pytest.approx(5.0)
    assert r.distance(np.array([2.0, 1.0, -0.3])) == pytest.approx(0.3)
    rng = np.random.default_rng(0)
    pts = np.array([r.sample(rng) for _ in range(4000)])
    assert np.allclose(pts[:, 2], 0.0) and np.linalg.norm(pts, axis=1).max() <= 10.0
    # uniform on the disc: E|x| = 2R/3
    assert np.linalg.norm(pts, axis=1).mean() == pytest.approx(20.0 / 3.0, rel=0.03)


@pytest.mark.parametrize("insertion, field", [
    ({"direction": None}, "insertion.radius"),
    ({"max_angle": 1.7}, "insertion.max_angle"),
    ({"radius": -1.0}, "insertion.radius"),
])
def test_bad_patches_are_rejected(insertion, field):
    raw = patch_scene(**insertion)
    raw["insertion"] = {k: v for k, v in raw["insertion"].items() if v is not None}
    if "direction" not in raw["insertion"]:
        raw["insertion"].pop("max_angle")
    with pytest.raises(InputError) as exc:
        scene_mod.from_dict(raw, "patch")
    assert field in str(exc.value)


def test_target_behind_the_patch_is_rejected():
    raw = patch_scene()
    raw["target"] = {"position": [0.0, 0.0, -5.0], "direction": [0.0, 0.0, 1.0]}
    with pytest.raises(InputError, match="behind the insertion patch"):
        scene_mod.from_dict(raw, "patch")
