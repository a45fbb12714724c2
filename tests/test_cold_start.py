"""Everything compiled that a plan runs is loaded during setup, never inside the timed search.

A fresh interpreter sets a problem up the way ``planning.plan`` and ``ompl.tools.Benchmark`` do
(``ss.setup()`` calls the planners' setup), records which numba specialisations are loaded,
solves, and checks that the search loaded none besides them.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys
from ompl import base as ob
from needle_ompl import plugins, scene as scene_mod
from needle_ompl.world import collision
from needle_ompl.anatomy import distance_field
from needle_ompl.planners import rgrrt_tree
from needle_ompl.planners.bottleneck import BottleneckPlanner
from needle_ompl.problem import NeedleProblem
from needle_ompl.scenes.random_spheres import random_spheres_scene

kernels = {"nearest_reachable": rgrrt_tree.nearest_reachable, "backward_arc": rgrrt_tree.backward_arc,
           "arc_clear_of_spheres": collision.arc_clear_of_spheres,
           "field_arc_free": distance_field._arc_free, "field_clearance": distance_field._clearance_batch}
which, planner = sys.argv[1], sys.argv[2]
scene = random_spheres_scene(3) if which == "spheres" else scene_mod.load(which)
problem = NeedleProblem(scene, "force")
inner = plugins.planner_factory(planner)(problem.si, problem, seed=3)
driver = BottleneckPlanner(problem.si, problem, inner)
problem.ss.setPlanner(driver)
before = {k: len(f.signatures) for k, f in kernels.items()}
problem.ss.setup()
after_setup = {k: len(f.signatures) for k, f in kernels.items()}
driver.solve(ob.PlannerTerminationCondition(lambda: len(driver.trace) >= 2))
after_solve = {k: len(f.signatures) for k, f in kernels.items()}
print(json.dumps({"before": before, "setup": after_setup, "solve": after_solve, "solved": len(driver.trace)}))
"""


@pytest.mark.parametrize(("which", "planner", "used"), [
    ("spheres", "rgrrt", {"nearest_reachable", "backward_arc", "arc_clear_of_spheres"}),
    ("spheres", "ompl-rrt", {"arc_clear_of_spheres"}),
    (str(ROOT / "scenes" / "lung_phantom" / "scene.yaml"), "rgrrt",
     {"nearest_reachable", "backward_arc", "field_arc_free", "field_clearance"}),
])
@pytest.mark.slow
def test_setup_loads_every_kernel_the_search_runs(which, planner, used):
    r = subprocess.run([sys.executable, "-c", PROBE, which, planner], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["solved"] >= 1
    assert got["before"]["nearest_reachable"] == 0, got  # a fresh interpreter (loading a
    # segmentation scene already queries its distance field: the scene check needs it)
    for name in used:
        assert got["setup"][name] >= 1, (name, got)
    assert got["solve"] == got["setup"], got  # nothing new was compiled or loaded while timed
