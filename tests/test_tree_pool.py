"""Parallel search trees sharing c_max (needle_ompl.driver.tree_pool), run for real in forked processes."""

from __future__ import annotations

import math
import os

import clirun
import numpy as np
import pytest
from plancheck import check_plan

from needle_ompl import force
from needle_ompl.driver import planning
from needle_ompl.driver.tree_pool import PlanSlot
from needle_ompl.path import NeedlePath
from needle_ompl.planners.bottleneck import RELAX, SLICE_ITERATIONS
from needle_ompl.scenes.random_spheres import random_spheres_scene


@pytest.mark.slow
def test_a_budget_in_iterations_gives_the_same_plan_for_the_same_seed_and_threads():
    scene = random_spheres_scene(1002)
    for threads in (1, 2, 3):
        a = planning.plan(scene, "force", seed=4, threads=threads, iterations=2 * SLICE_ITERATIONS)
        b = planning.plan(scene, "force", seed=4, threads=threads, iterations=2 * SLICE_ITERATIONS)
        assert a.solved and b.solved
        assert np.array_equal(a.path.curvature, b.path.curvature)
        assert np.array_equal(a.path.length, b.path.length)
        if threads == 1:  # several trees' improvements merge by the clock; the plan is one
            assert [e.objective_cost for e in a.trace] == [e.objective_cost for e in b.trace]
        assert [t["best_cost"] for t in a.stats.get("trees", [])] == [
            t["best_cost"] for t in b.stats.get("trees", [])]
        assert a.stats["threads"] == threads
        searching = max(1, threads - 1)  # with more than one, the last is the polisher
        assert [t["role"] for t in a.stats.get("trees", [])] == (
            [] if threads == 1 else ["search"] * searching + ["polisher"])
        assert a.stats["iterations"] >= searching * 2 * SLICE_ITERATIONS
        if threads > 1:  # the polisher ran a round on the cheapest plan of the first meeting
            assert a.stats["trees"][-1]["refinements"] >= 1
        check_plan(planning.plan_to_dict(a), scene.to_dict())


@pytest.mark.slow
def test_every_tree_prunes_by_the_cheapest_plan_of_any():
    """Three trees (and the polisher) meet at every slice: at the last meeting each was told
    the same cheapest cost, that of a plan one of them (or the polisher) found, and each
    prunes at it (times the refined search's relaxation), also the trees whose own plans cost
    more."""
    scene = random_spheres_scene(1007)
    r = planning.plan(scene, "force", seed=3, threads=4, iterations=4 * SLICE_ITERATIONS)
    trees = [t for t in r.stats["trees"] if t["role"] == "search"]
    assert len(trees) == 3 and r.solved
    shared = {t["shared_cost"] for t in trees}
    assert len(shared) == 1 and None not in shared
    shared_cost = shared.pop()
    costs = {e.objective_cost for e in r.trace}
    assert shared_cost in costs or any(t["best_cost"] == shared_cost for t in trees)
    factor = RELAX["force"] / (1.0 + r.epsilon)
    for t in trees:
        own = math.inf if t["best_cost"] is None else t["best_cost"]
        assert t["threshold"] <= min(own, shared_cost) * factor * (1 + 1e-12)
    pruned_by_other = [t for t in trees if t["best_cost"] is None or t["best_cost"] > shared_cost]
    assert pruned_by_other, "every tree found the same cost: the scene shows no sharing"
    assert all(t["shared_updates"] >= 1 for t in pruned_by_other)
    assert all(t["threshold"] < t["best_cost"] * factor for t in pruned_by_other if t["best_cost"])
    # the merged trace is the trees' improvements in time order, each cheaper than the last
    costs = [e.objective_cost for e in r.trace]
    assert all(b < a for a, b in zip(costs, costs[1:], strict=False))
    times = [e.time for e in r.trace]
    assert times == sorted(times)


def test_two_trees_within_a_time_budget():
    scene = random_spheres_scene(1001)
    r = planning.plan(scene, "force", time_budget=0.6, seed=0, threads=2, refine=False)
    assert r.solved and r.stats["threads"] == 2
    assert r.stats["wall_time"] < 0.6 + 0.5
    assert [t["role"] for t in r.stats["trees"]] == ["search", "search"]  # no polisher without refinement
    assert all(t["iterations"] > 0 for t in r.stats["trees"])
    check_plan(planning.plan_to_dict(r), scene.to_dict())
    assert math.isfinite(r.stats["first_solution_time"])


def test_the_polisher_refines_the_cheapest_plan_while_the_tree_searches():
    """With a budget in seconds the search tree hands each plan it accepts to the polisher at
    once; each polisher round that gains is in the trace (no c_max), starting from a cost the
    trace already holds, and the plan is the polisher's, valid and costed by the force model."""
    scene = random_spheres_scene(1001)
    r = planning.plan(scene, "force", time_budget=1.5, seed=0, threads=2)
    search, polisher = r.stats["trees"]
    assert (search["role"], polisher["role"]) == ("search", "polisher") and r.solved
    assert search["polishings"] == 0 and search["iterations"] > 0
    assert polisher["refinements"] >= 3
    polished = [e for e in r.trace if e.source == "polisher"]
    assert polished, "no polisher round gained"
    assert {e.source for e in r.trace} <= {"search", "polisher"}  # no polishing between slices
    seen = set()
    for e in r.trace:
        if e.source == "polisher":
            assert e.sampled_cost in seen and math.isinf(e.c_max)  # polished from a plan reported before
        seen.add(e.objective_cost)
    assert r.trace[-1] is polished[-1] and polisher["best_cost"] == r.trace[-1].objective_cost
    assert polisher["best_cost"] < search["best_cost"]
    assert force.bottleneck_cost(r.path.curvature, r.path.length, scene.force_model) == pytest.approx(
        r.trace[-1].objective_cost, rel=1e-12)
    plan = planning.plan_to_dict(r)
    check_plan(plan, scene.to_dict())
    assert plan["trace"][-1]["c_max"] is None and plan["trace"][-1]["source"] == "polisher"


def test_a_plan_slot_holds_the_cheapest_plan_across_a_fork():
    slot = PlanSlot.make()
    a = NeedlePath(np.array([0.01]), np.array([0.0]), np.array([10.0]))
    b = NeedlePath(np.array([0.02, 0.0]), np.array([1.0, 0.0]), np.array([5.0, 5.0]))
    assert slot.take(0.0) == (0.0, None)
    slot.put(a, 3.0)
    pid = os.fork()
    if pid == 0:  # a child writes a cheaper plan, then a dearer one that must not replace it
        slot.put(b, 2.0)
        slot.put(a, 2.5)
        os._exit(0)
    os.waitpid(pid, 0)
    version, (path, cost) = slot.take(0.0)
    assert version == 2.0 and cost == 2.0 and np.array_equal(path.length, b.length)
    assert slot.take(version) == (version, None)


def cli(*args):
    return clirun.run(*args)


@pytest.mark.parametrize("args, word", [
    (("--threads", "0"), "--threads"),
    (("--threads", "2", "--planner", "ompl-rrt"), "--threads"),
    (("--iterations", "0"), "--iterations"),
    (("--iterations", "100", "--planner", "ompl-est"), "--iterations"),
])
def test_bad_thread_and_iteration_options(tmp_path, args, word):
    scene = tmp_path / "s.json"
    import json

    scene.write_text(json.dumps(random_spheres_scene(1001).to_dict()))
    out = tmp_path / "p.json"
    r = cli("plan", scene, *args, "--out", out)
    assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


@pytest.mark.slow
def test_plan_command_with_threads_and_iterations(tmp_path):
    import json

    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(random_spheres_scene(1001).to_dict()))
    outs = []
    for i in range(2):
        out = tmp_path / f"p{i}.json"
        r = cli("plan", scene, "--threads", 2, "--iterations", SLICE_ITERATIONS, "--seed", 5, "--out", out)
        assert r.returncode == 0, r.stderr
        assert "in 1 tree and a polisher" in r.stdout and f"{SLICE_ITERATIONS} iterations)" in r.stdout
        outs.append(json.loads(out.read_text()))
        trace = outs[-1]["trace"]  # the summary: the search's last plan as sampled -> the plan's cost
        origin = [e for e in trace if e["source"] == "search"][-1]["refinement"]["before"]
        assert f"refined {origin:.4g} -> {trace[-1]['refinement']['after']:.4g} mN/mm" in r.stdout
    assert outs[0]["segments"] == outs[1]["segments"]
    assert outs[0]["stats"]["threads"] == 2
