"""Plan refinement, checked independently: costs by ODE integration and by the force model's own
bottleneck routine, geometry by RK4 and analytic sphere distances at 0.1 mm, optimality by
perturbing every parameter of refined plans."""

from __future__ import annotations

import dataclasses
import json
import math

import clirun
import numpy as np
import pytest
from plancheck import check_plan, rk4_centreline
from scipy.integrate import solve_ivp

from needle_ompl import force
from needle_ompl.driver import planning
from needle_ompl.geometry import arc_apply, arc_to_point
from needle_ompl.params import PRESETS
from needle_ompl.path import NeedlePath
from needle_ompl.planners.refine import plan_cost, plan_valid, refine
from needle_ompl.planners.refine_rounds import refine_for
from needle_ompl.problem import NeedleProblem
from needle_ompl.scene import Needle, Scene
from needle_ompl.scenes.random_spheres import random_spheres_scene
from needle_ompl.world.obstacles import Sphere


def ode_bottleneck(kappa: np.ndarray, length: np.ndarray, params) -> float:
    """The follow-the-leader bottleneck by integration: for every tip depth at a segment join
    (within a segment a shape's peak only grows with depth) and each parameter set in force
    there, dn/ds = -mu (f_c + kappa n) from the tip (n = F_p) to the base with solve_ivp,
    reading kappa n at each segment's proximal end."""
    best = 0.0
    for k in range(kappa.size):
        sets = []
        if params.is_single or kappa[k] <= 0.9 * params.kappa_max:
            sets.append(params.track("rot"))
        if not params.is_single and kappa[k] >= 0.1 * params.kappa_max:
            sets.append(params.track("norot"))
        for F_p, mu in sets:
            n = F_p
            for i in range(k, -1, -1):
                sol = solve_ivp(lambda s, y, i=i, mu=mu: [-mu * (params.f_c + kappa[i] * y[0])],
                                (float(length[i]), 0.0), [n], method="DOP853", rtol=1e-13, atol=1e-12)
                n = float(sol.y[0, -1])
                best = max(best, float(kappa[i]) * n)
    return best


def planned(scene: Scene, objective: str = "force", t: float = 0.5, seed: int = 1, refine_plans: bool = True,
            iterations: int | None = None):
    return planning.plan(scene, objective, "rgrrt", t, seed, refine=refine_plans, iterations=iterations)


@pytest.fixture(scope="module")
def sphere_plans():
    """Refined force plans of four sphere scenes with their problems, each from a budget of
    40,000 iterations (a budget in seconds may cut the last refinement short)."""
    out = []
    for s in (1000, 1003, 1007, 1011):
        scene = random_spheres_scene(s)
        result = planning.plan(scene, "force", "rgrrt", seed=1, iterations=40_000)
        assert result.solved
        out.append((scene, NeedleProblem(scene, "force"), result))
    return out


@pytest.mark.slow
def test_in_loop_refinement_lowers_the_cost_and_records_it(sphere_plans):
    for scene, _, result in sphere_plans:
        plan = planning.plan_to_dict(result)
        assert plan["refine"] is True
        refined = [e for e in plan["trace"] if e["refinement"] is not None]
        assert refined
        for e in refined:
            assert e["refinement"]["after"] <= e["refinement"]["before"]
            assert e["refinement"]["after"] == pytest.approx(e["max_force"], rel=1e-12)
        assert refined[0]["refinement"]["after"] < 0.95 * refined[0]["refinement"]["before"]
        unrefined = planning.plan_to_dict(planned(scene, refine_plans=False))
        assert unrefined["refine"] is False
        assert all(e["refinement"] is None for e in unrefined["trace"])
        assert plan["max_force"] < unrefined["max_force"]


def test_refined_cost_is_the_force_model_bottleneck_and_the_ode_one(sphere_plans):
    for _, problem, result in sphere_plans:
        p = result.path
        reported = result.trace[-1].objective_cost
        model = problem.params
        assert reported == pytest.approx(force.bottleneck_cost(p.curvature, p.length, model), rel=1e-12)
        assert reported == pytest.approx(ode_bottleneck(p.curvature, p.length, problem.params), rel=1e-9)


def test_refined_plans_are_valid_at_a_tenth_of_a_millimetre(sphere_plans):
    for scene, _, result in sphere_plans:
        plan = planning.plan_to_dict(result)
        check_plan(plan, scene.to_dict())
        dense, tangent = rk4_centreline(plan, h=0.1)
        r_tube = scene.needle.tube_radius
        for ob in scene.obstacles:
            assert (np.linalg.norm(dense - ob.center, axis=1) - ob.radius).min() >= r_tube
        assert np.linalg.norm(dense[0] - scene.insertion) <= 1e-6  # exactly on the insertion site
        assert np.linalg.norm(dense[-1] - scene.target) <= 1e-5
        assert float(tangent @ scene.target_direction) >= 1.0 - 1e-9
        assert np.all(np.diff(dense[:, 2]) > -1.0)  # sanity: a forward curve, no folding back
        assert plan["length"] <= scene.needle.max_length


def backward_parameters(path: NeedlePath) -> list[tuple[float, float, float]]:
    """(kappa, phi, length) tip to base."""
    return list(zip(path.curvature[::-1], path.bend_angle[::-1], path.length[::-1], strict=True))


def reconnected(problem: NeedleProblem, tip: tuple[np.ndarray, np.ndarray],
                segs: list[tuple[float, float, float]]) -> NeedlePath | None:
    """The plan from the tip frame back along ``segs`` (tip to base, all but the last), its
    last arc re-solved to end on the insertion point; None if no arc reaches it."""
    p, R = tip
    for k, phi, ell in segs:
        p, R = arc_apply(p, R, k, phi, -ell)
    arc = arc_to_point(p, R, problem.scene.insertion, problem.scene.needle.kappa_max, backward=True)
    if arc is None:
        return None
    full = [*segs, arc][::-1]
    base_p, base_R = arc_apply(p, R, arc[0], arc[1], -arc[2])
    return NeedlePath(np.array([s[0] for s in full]), np.array([s[1] for s in full]),
                      np.array([s[2] for s in full]), base_p, base_R)


@pytest.mark.slow
def test_no_perturbation_of_a_refined_plan_lowers_its_cost(sphere_plans):
    """Each plan refined until its rounds converge (the planner's budget may end its polishing
    midway; no remeshed passes, which only lower a converged plan further): every parameter of
    every arc but the connecting one, moved by a range of steps each way (the last arc
    re-solved so the plan stays connected): no valid neighbour is 0.5 % cheaper."""
    steps = {0: (1e-4, 1e-3, 4e-3), 1: (1e-3, 1e-2, 5e-2), 2: (0.01, 0.1, 1.0)}
    for _, problem, result in sphere_plans:
        refined = refine_for(problem, result.path, remeshes=0)
        path = refined.path
        cost = plan_cost(problem, path)
        assert cost == pytest.approx(refined.after, rel=1e-12) and cost <= result.trace[-1].objective_cost
        tip = path.end_pose()
        segs = backward_parameters(path)[:-1]
        tried = 0
        for j in range(len(segs)):
            for which, sizes in steps.items():
                for h in sizes:
                    for sign in (-1.0, 1.0):
                        moved = [list(s) for s in segs]
                        moved[j][which] += sign * h
                        if moved[j][0] < 0.0 or moved[j][2] < 0.0:
                            continue
                        cand = reconnected(problem, tip, [tuple(s) for s in moved])
                        if cand is None or not plan_valid(problem, cand):
                            continue
                        tried += 1
                        assert plan_cost(problem, cand) >= cost * (1.0 - 0.005), (j, which, sign * h)
        assert tried > 4 * len(segs)


def free_scene(target, direction, model="shear-double") -> Scene:
    return Scene(name="free", needle=Needle(kappa_max=0.02, diameter=1.0, clearance=1.0, max_length=200.0),
                 insertion=np.zeros(3), target=np.asarray(target, float),
                 target_direction=np.asarray(direction, float) / np.linalg.norm(direction),
                 obstacles=(), force_model=PRESETS[model], bounds_low=np.array([-60.0, -60.0, -5.0]),
                 bounds_high=np.array([60.0, 60.0, 140.0]))


@pytest.mark.parametrize("model", ["shear-double", "force-single"])
@pytest.mark.slow
def test_obstacle_free_refinements_from_different_plans_agree(model):
    """A target pose off the straight line, no obstacles: plans found with different seeds
    (different shapes and costs) refine until converged to the same cost within 0.5 % (with
    the double model, across its segment types' band edges). Among the starts, seeds 6 and 9
    of the single model stop 0.6-0.7 % above the others when no pass remeshes the plan."""
    scene = free_scene([20.0, 0.0, 100.0], [0.35, 0.0, 1.0], model)
    problem = NeedleProblem(scene, "force")
    costs, starts = [], []
    for seed in range(4, 10):
        r = planned(scene, seed=seed, refine_plans=False, iterations=3000)  # the same starts on any machine
        assert r.solved
        starts.append(plan_cost(problem, r.path))
        out = refine_for(problem, r.path)
        assert plan_valid(problem, out.path)
        costs.append(out.after)
    assert max(starts) > 1.02 * min(starts)  # the starts differ
    assert max(costs) <= min(costs) * 1.005, costs


@pytest.mark.parametrize("model", ["shear-double", "force-single"])
def test_a_curved_plan_of_a_straight_target_refines_to_zero(model):
    """The target pose lies on the straight line from the insertion site: an S-shaped plan
    there refines to a straight needle, cost 0."""
    scene = free_scene([10.0, 5.0, 100.0], [10.0, 5.0, 100.0], model)
    problem = NeedleProblem(scene, "force")
    tip = (scene.target, problem.target_rotation)
    path = reconnected(problem, tip, [(0.01, 0.0, 20.0), (0.012, math.pi, 20.0)])
    assert path is not None and plan_valid(problem, path) and plan_cost(problem, path) > 1.0
    out = refine_for(problem, path, 3.0)
    assert plan_valid(problem, out.path)
    assert out.after <= 1e-9
    assert out.path.total_length == pytest.approx(float(np.linalg.norm(scene.target)), abs=1e-3)


def test_refinement_is_reproducible_and_never_worse():
    scene = random_spheres_scene(1004)
    problem = NeedleProblem(scene, "force")
    r = planned(scene, refine_plans=False, iterations=3000)
    a, b = refine(problem, r.path), refine(problem, r.path)
    assert a.after == b.after and np.array_equal(a.path.curvature, b.path.curvature)
    assert a.after <= a.before and plan_valid(problem, a.path)


def test_length_refinement_shortens_and_stays_valid():
    scene = random_spheres_scene(1003)
    problem = NeedleProblem(scene, "length")
    r = planned(scene, "length", refine_plans=False, iterations=3000)
    out = refine_for(problem, r.path, 1.0)
    assert plan_valid(problem, out.path)
    assert out.after <= out.before
    assert out.after == pytest.approx(out.path.total_length)
    chord = float(np.linalg.norm(scene.target - scene.insertion))
    assert out.after >= chord  # no plan is shorter than the straight line


def test_refinement_keeps_clear_of_a_sphere_it_grazes():
    """One sphere right on the straight line: the refined plan bends round it, keeping the
    tube radius plus the planner's margin at a tenth of a millimetre."""
    scene = dataclasses.replace(free_scene([0.0, 0.0, 110.0], [0.0, 0.0, 1.0]),
                                obstacles=(Sphere(np.array([0.0, 0.0, 55.0]), 6.0),))
    problem = NeedleProblem(scene, "force")
    r = planned(scene, t=0.3)
    assert r.solved and plan_valid(problem, r.path)
    pts = r.path.sample(0.1).points
    assert (np.linalg.norm(pts - [0.0, 0.0, 55.0], axis=1) - 6.0).min() >= scene.needle.tube_radius + 0.02


def cli(*args):
    return clirun.run(*args)


@pytest.mark.slow
def test_refine_command_writes_a_cheaper_valid_plan(tmp_path):
    scene = random_spheres_scene(1007)
    scene_file = tmp_path / "s.json"
    scene_file.write_text(json.dumps(scene.to_dict()))
    raw = tmp_path / "raw.json"
    # the same raw plan on any machine; 20,000 iterations find one (the search's third) that
    # converges in half the rounds of the first
    r = cli("plan", scene_file, "--iterations", 20_000, "--no-refine", "--out", raw)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "sub" / "refined.json"
    r = cli("refine", raw, "--time", 2, "--out", out)  # refine has no budget but seconds: room for a round
    # on a loaded machine (0.5 s there sometimes ended before its first round, no gain)
    assert r.returncode == 0, r.stderr
    before, after = json.loads(raw.read_text()), json.loads(out.read_text())
    assert after["refinement"]["before"] == pytest.approx(before["max_force"])
    assert after["max_force"] == pytest.approx(after["refinement"]["after"], rel=1e-12)
    assert after["max_force"] < before["max_force"]
    check_plan(after, scene.to_dict())
    r = cli("refine", raw, "--cost", "length", "--time", 0.3)
    assert r.returncode == 0 and "(length)" in r.stdout
    converged = []
    for k in range(2):  # until converged: the same plan from the same plan, on any machine
        out = tmp_path / f"converged{k}.json"
        r = cli("refine", raw, "--converge", "--remeshes", 1, "--out", out)
        assert r.returncode == 0, r.stderr
        converged.append(json.loads(out.read_text()))
    assert converged[0]["segments"] == converged[1]["segments"]
    assert converged[0]["max_force"] < before["max_force"]
    check_plan(converged[0], scene.to_dict())


def test_refine_command_rejects_bad_input(tmp_path):
    scene = random_spheres_scene(1007)
    scene_file = tmp_path / "s.json"
    scene_file.write_text(json.dumps(scene.to_dict()))
    raw = tmp_path / "raw.json"
    assert cli("plan", scene_file, "--time", 0.1, "--out", raw).returncode == 0
    unsolved = tmp_path / "unsolved.json"
    unsolved.write_text(json.dumps({**json.loads(raw.read_text()), "segments": []}))
    noscene = tmp_path / "noscene.json"
    missing = {"source": str(tmp_path / "x.json")}
    noscene.write_text(json.dumps({**json.loads(raw.read_text()), "scene": missing}))
    cases = [((tmp_path / "missing.json",), "not found"), ((scene_file,), "format"),
             ((unsolved,), "segments"), ((noscene,), "scene.source"), ((raw, "--time", "-1"), "--time"),
             ((raw, "--time", "nan"), "--time"), ((raw, "--remeshes", "-1"), "--remeshes")]
    for args, word in cases:
        out = tmp_path / "out.json"
        r = cli("refine", *args, "--out", out)
        assert r.returncode == 2, (args, r.stderr)
        assert word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not out.exists()
