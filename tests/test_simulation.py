"""Closed-loop insertion: zero noise executes the plan, whole-insertion costs against the force
model, the estimator against known truth, curvature limits, determinism, kill/resume, bad input."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import clirun
import numpy as np
import pytest
from jobfiles import wait_for_lines

from needle_ompl import force, params
from needle_ompl.driver.planning import plan
from needle_ompl.geometry import arc_apply, frame_from_direction
from needle_ompl.path import NeedlePath, from_dict
from needle_ompl.problem import NeedleProblem
from needle_ompl.scenes.random_spheres import random_spheres_scene
from needle_ompl.simulation import controller as controller_module
from needle_ompl.simulation.arcs import bevel_angle, merged_segments
from needle_ompl.simulation.connect import PrefixEnvelope, with_prefix
from needle_ompl.simulation.controller import Controller, Loop
from needle_ompl.simulation.correction import pieces
from needle_ompl.simulation.needle import Uncertainty
from needle_ompl.simulation.outcome import outcome
from needle_ompl.simulation.replanner import CONE, Prefix, Replanner
from needle_ompl.simulation.risk import cvar
from needle_ompl.simulation.run import simulate
from needle_ompl.simulation.sensing import fit_factor, fit_tip, kabsch, read_sensor, trace
from needle_ompl.studies.simulations import summarise

CLI = [sys.executable, "-m", "needle_ompl.cli"]
NOISY = Uncertainty(kappa_sd=0.15, sensor_sd=0.3)


@pytest.fixture(scope="module")
def sphere_case():
    scene = random_spheres_scene(0)
    result = plan(scene, "force", "rgrrt", 0.5, 0)
    assert result.path is not None
    return scene, NeedleProblem(scene, "force"), result.path


def _segments(path: NeedlePath) -> np.ndarray:
    k, phi, ell = merged_segments(path.curvature, path.bend_angle, path.length)
    return np.column_stack([k, np.cos(phi) * (k > 0), np.sin(phi) * (k > 0), ell])


@pytest.mark.parametrize("open_loop", [False, True])
def test_without_noise_the_loop_executes_the_initial_plan(sphere_case, open_loop):
    scene, problem, path = sphere_case
    ex = simulate(problem, path, Uncertainty(), Loop(open_loop=open_loop), 7)
    cut, measured = outcome(problem, ex.path)
    for executed in (ex.path, cut):
        assert np.allclose(_segments(executed), _segments(path), rtol=0, atol=1e-9)
    assert all(r.outcome == "on plan" for r in ex.replans)
    assert len(ex.replans) == (0 if open_loop else int(path.total_length // 2.0))
    planned = force.bottleneck_cost(path.curvature, path.length, scene.force_model)
    assert measured["peak_force"] == pytest.approx(planned, rel=1e-9)
    assert measured["target_error"] < 1e-8
    assert cut.total_length == pytest.approx(path.total_length, abs=1e-6)


def test_without_noise_in_heterogeneous_tissue_the_plan_and_its_cost_stand():
    from needle_ompl import scene as scene_mod
    from needle_ompl.commands.experiment_cmd import default_lung_scene

    scene = scene_mod.load(default_lung_scene())
    result = plan(scene, "force", "rgrrt", 2.0, 1)
    problem = NeedleProblem(scene, "force")
    ex = simulate(problem, result.path, Uncertainty(), Loop(), 3)
    _, measured = outcome(problem, ex.path)
    p = result.path
    planned = force.bottleneck_cost(p.curvature, p.length, scene.force_model, p.tissue)
    assert measured["peak_force"] == pytest.approx(planned, rel=1e-9)


@pytest.mark.parametrize("preset", sorted(params.PRESETS))
def test_prefix_envelope_equals_the_bottleneck_of_the_whole_path(preset):
    """Tracks of a random completion run through a random prefix by the envelope of lines give
    force.bottleneck_cost of prefix + completion (the two-track rule over the whole path)."""
    P = params.PRESETS[preset]
    rng = np.random.default_rng(5)
    for _ in range(200):
        S, C = rng.integers(0, 15), rng.integers(1, 6)
        kp = rng.choice([0.0, 0.2, 0.5, 0.9, 1.0], S) * P.kappa_max
        lp = rng.uniform(0.1, 20.0, S)
        kc = rng.choice([0.0, 0.2, 0.5, 0.9, 1.0], C) * P.kappa_max
        lc = rng.uniform(0.1, 20.0, C)
        tissue = force.Tissue(rng.uniform(0.5, 2.0, S) * P.mu_rot, rng.uniform(0.5, 2.0, S) * P.mu_norot,
                              rng.uniform(0.5, 2.0, S) * P.f_c)
        tracks = force.INITIAL_STATE
        for k, ell in zip(kc[::-1], lc[::-1], strict=True):
            tracks = force.edge_update(tracks, k, ell, P)
        env = PrefixEnvelope(kp, lp, tissue.mu_rot, tissue.mu_norot, tissue.f_c, P).arrays()
        whole = force.Tissue(*(np.concatenate([getattr(tissue, a), np.full(C, getattr(P, a))])
                               for a in ("mu_rot", "mu_norot", "f_c")))
        ref = force.bottleneck_cost(np.concatenate([kp, kc]), np.concatenate([lp, lc]), P, whole)
        assert with_prefix(*tracks, *env) == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_a_replanned_completion_costs_what_the_force_model_says(sphere_case):
    """The replanner's cost of prefix + completion equals force.bottleneck_cost of the segments."""
    scene, problem, path = sphere_case
    model = scene.force_model
    for depth in (6.0, 30.0, 70.0):
        replanner = Replanner(problem, path, np.random.default_rng(1))
        prefix = Prefix()
        kap, lens = force.prefix(path.curvature, path.length, depth)
        for k, ell in zip(kap, lens, strict=True):
            prefix.add(float(k), float(ell), (model.mu_rot, model.mu_norot, model.f_c))
        sub = NeedlePath(kap, path.bend_angle[: kap.size], lens, path.start_position, path.start_rotation)
        p, R = sub.end_pose()
        # the tip off the plan: 0.2 mm aside, tilted by 0.01 rad
        p = p + 0.2 * R[:, 0]
        R = frame_from_direction(R[:, 2] + 0.01 * R[:, 1], R[:, 0])
        found = replanner.replan(p, R, prefix, 1.0, 5.0)
        assert found is not None
        arcs, cost = found
        k_all = np.concatenate([kap, [a.kappa for a in arcs]])
        l_all = np.concatenate([lens, [a.length for a in arcs]])
        assert cost == pytest.approx(force.bottleneck_cost(k_all, l_all, model), rel=1e-9)
        assert all(a.kappa <= scene.needle.kappa_max + 1e-12 for a in arcs)
        # run from the tip, the completion ends at the target up to its one kink (<= CONE)
        q, Q, phi = p, R, 0.0
        for a in arcs:
            if a.bend is not None:
                phi = bevel_angle(a.bend, Q)
            q, Q = arc_apply(q, Q, a.kappa, phi, a.length)
        assert np.linalg.norm(q - scene.target) < 0.05 + CONE * sum(a.length for a in arcs)


@pytest.mark.slow
def test_executed_curvature_stays_within_the_runs_true_kappa_max(sphere_case):
    _, problem, path = sphere_case
    u = Uncertainty(kappa_sd=0.2, kappa_noise=0.2, phi_sd=0.1, sensor_sd=0.3)
    for seed in range(4):
        ex = simulate(problem, path, u, Loop(), seed)
        assert ex.true_kappa_max == pytest.approx(ex.factor * problem.scene.needle.kappa_max)
        assert ex.path.curvature.max() <= ex.true_kappa_max + 1e-12
        assert ex.path.curvature.min() >= 0.0


@pytest.mark.slow
def test_the_same_seed_gives_the_same_insertion(sphere_case):
    _, problem, path = sphere_case
    loop = Loop(replan_time=30.0)  # no replan is cut short by the clock
    a = simulate(problem, path, NOISY, loop, 11)
    b = simulate(problem, path, NOISY, loop, 11)
    c = simulate(problem, path, NOISY, loop, 12)
    assert np.array_equal(_segments(a.path), _segments(b.path))
    assert [r.outcome for r in a.replans] == [r.outcome for r in b.replans]
    assert a.factor == b.factor != c.factor
    assert not np.array_equal(_segments(a.path)[:5], _segments(c.path)[:5])


@pytest.mark.slow
def test_closing_the_loop_hits_the_target(sphere_case):
    _, problem, path = sphere_case
    closed, opened = [], []
    for seed in range(6):
        # the budget is not under test here: no replan is cut short on a loaded machine
        for loop, out in ((Loop(replan_time=5.0), closed), (Loop(open_loop=True), opened)):
            _, m = outcome(problem, simulate(problem, path, NOISY, loop, seed).path)
            out.append(m["target_error"])
    assert np.median(closed) < 0.5
    assert np.max(closed) < 1.0
    assert np.median(closed) < 0.3 * np.median(opened)


def test_a_rejoin_returns_to_the_plan_and_ends_at_its_end(sphere_case):
    """From a tip 0.4 mm off the plan, the rejoined rest of the plan, propagated with the
    geometry module, reaches the plan's end (its target) and keeps clear of every sphere."""
    scene, problem, path = sphere_case
    ins = Controller(problem, path, NOISY, Loop(replan_every=10.0, local=True), np.random.default_rng(0))
    planned = (ins.pb, ins.Rb)
    pe = ins.pb + 0.4 * ins.Rb[:, 0]
    b, ell = pieces(ins.arcs, ins.left, ins.phi_cmd, ins.started, ins.Rb, bevel_angle)
    arcs = ins._rejoin(pe, ins.Rb, b, ell, planned, math.inf)
    assert arcs is not None
    q, Q = pe, ins.Rb
    for a in arcs:
        phi = 0.0 if a.bend is None else bevel_angle(a.bend, Q)
        for s in np.linspace(0.0, a.length, 11)[1:]:
            x, _ = arc_apply(q, Q, a.kappa, phi, s)
            gap = min(np.linalg.norm(x - np.asarray(o.center)) - o.radius for o in scene.obstacles)
            assert gap >= scene.needle.diameter / 2.0
        q, Q = arc_apply(q, Q, a.kappa, phi, a.length)
    end = path.frames()[-1][0]
    assert np.linalg.norm(q - end) < 0.05  # TOLERANCE across the tangent, CONE over the last piece


def test_curvature_factor_and_tip_are_recovered_from_noisy_readings():
    """Readings of a needle bending 0.8 x its command: the factor fit converges to 0.8 and the
    tip estimate beats a single reading."""
    rng = np.random.default_rng(4)
    steps = np.array([(0.015, 0.3 if j < 60 else 2.0, 0.5) for j in range(160)])
    p0, R0 = np.zeros(3), np.eye(3)
    truth, R_true = trace(steps[:, 0].copy(), steps[:, 1].copy(), steps[:, 2].copy(), 0.8, p0, R0)
    readings = [read_sensor(t, R_true, 0.3, rng.standard_normal(5)) for t in truth]
    z = np.array([r[0] for r in readings])
    f = 1.0
    for _ in range(6):
        f = fit_factor(f, steps, z, p0, R0, 0.3)
    assert f == pytest.approx(0.8, abs=0.01)
    chain, R_chain = trace(steps[:, 0].copy(), steps[:, 1].copy(), steps[:, 2].copy(), f, p0, R0)
    p_est, R_est = fit_tip(chain[-41:], R_chain, readings[-41:], False, 225.0)
    assert np.linalg.norm(p_est - truth[-1]) < 0.15
    assert float(R_est[:, 2] @ R_true[:, 2]) > math.cos(0.01)


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(12, 3))
    Q = frame_from_direction(np.array([0.3, -0.4, 0.8]), np.array([1.0, 0.2, 0.0]))
    c = np.array([1.0, -2.0, 3.0])
    Q2, c2 = kabsch(A, A @ Q.T + c, np.ones(12))
    assert np.allclose(Q2, Q, atol=1e-12) and np.allclose(c2, c, atol=1e-12)


def test_outcome_is_measured_where_the_needle_stopped():
    """Straight along +z to depth 30 and to depth 50 beside a target 2 mm aside at depth 30:
    errors 2 mm and hypot(2, 20) mm (the outcome never moves the stop); clearance to a ball is
    its centre distance minus its radius."""
    from needle_ompl import scene as scene_mod

    scene = scene_mod.from_dict({
        "needle": {"kappa_max": 0.02, "diameter": 1.0, "clearance": 1.0, "max_length": 100.0},
        "insertion": {"position": [0, 0, 0]}, "target": {"position": [2.0, 0, 30.0]},
        "obstacles": [{"type": "sphere", "center": [-6.0, 0.0, 15.0], "radius": 3.0}],
        "force_model": "shear-double"}, "test")
    problem = NeedleProblem(scene, "force")
    cut, m = outcome(problem, NeedlePath([0.0], [0.0], [30.0]))
    assert cut.total_length == pytest.approx(30.0, abs=1e-12)
    assert m["target_error"] == pytest.approx(2.0, abs=1e-9)
    assert m["clearance"] == [pytest.approx(3.0, abs=1e-9)]
    assert not m["margin"] and not m["contact"]
    _, m = outcome(problem, NeedlePath([0.0], [0.0], [50.0]))
    assert m["target_error"] == pytest.approx(math.hypot(2.0, 20.0), abs=1e-9)


def test_open_loop_stops_at_the_plans_end_whatever_the_true_tip_does(sphere_case):
    """The controller stops from its estimate: open loop that is the dead-reckoned plan, which
    ends at the target, so a needle that bends less than planned (its true tip short of the
    target, still approaching it) stops at the plan's length all the same."""
    scene, problem, path = sphere_case
    ex = next(e for e in (simulate(problem, path, Uncertainty(kappa_sd=0.3), Loop(open_loop=True), seed)
                          for seed in range(50)) if e.factor < 0.85)
    assert ex.path.total_length == pytest.approx(path.total_length, abs=1e-9)
    tip = ex.path.sample(0.5)
    ahead = float(tip.tangents[-1] @ (scene.target - tip.points[-1]))
    assert ahead > 0.01  # the true tip would still approach the target


def test_summary_statistics_against_numpy():
    rng = np.random.default_rng(3)
    recs = [{"planned": True, "target_error": float(e), "peak_force": float(f), "target_angle": 0.01,
             "margin": bool(i % 7 == 0), "contact": bool(i % 11 == 0), "insertion_force": 100.0,
             "shear_depth": 10.0 if i % 5 == 0 else None, "f_shear": 17.6,
             "replan_times": [0.01, 0.02], "replans": 2, "replan_outcomes": {"kept": 0},
             "scene": i % 3, "plan_max_force": (5.0, 19.6, 17.6)[i % 3],
             "plan_p_damage": (0.0, 1.0, 0.0)[i % 3]}
            for i, (e, f) in enumerate(zip(rng.uniform(0, 1, 40), rng.uniform(1, 10, 40), strict=True))]
    s = summarise(recs, 40)
    peaks = np.array([r["peak_force"] for r in recs])
    assert s["peak_force"]["cvar90"] == pytest.approx(np.sort(peaks)[-4:].mean())
    assert cvar(np.arange(10.0)) == 9.0
    assert s["target_error"]["q90"] == pytest.approx(np.quantile([r["target_error"] for r in recs], 0.9))
    assert s["collisions"] == {"margin": 6, "contact": 4}
    assert s["sheared"] == pytest.approx(8 / 40)
    assert s["replan_hz"]["median"] == pytest.approx(75.0) and s["replan_hz"]["min"] == pytest.approx(50.0)
    # scene 1's plan passes the shear median; scene 2's only reaches it
    assert s["plans_above_shear"] == [{"scene": 1, "plan_max_force": 19.6, "f_shear": 17.6,
                                       "plan_p_damage": 1.0}]
    assert summarise([{**r, "f_shear": None} for r in recs], 40)["plans_above_shear"] is None


# -- the command -------------------------------------------------------------------------------


def _records(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]


SIM = ["simulate", "spheres", "--envs", "1", "--time", "0.5", "--kappa-sd", "0.15", "--sensor-sd", "0.3"]


@pytest.mark.slow
def test_cli_records_summary_and_viewer(tmp_path):
    out = tmp_path / "sim"
    res = clirun.run(*SIM, "--runs", "3", "--workers", "1", "--out", out)
    assert res.returncode == 0, res.stderr
    recs = _records(out)
    assert sorted(r["run"] for r in recs) == [0, 1, 2]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 3 and summary["complete"]
    for r in recs:
        model = params.resolve(json.loads((out / "plans" / "scene_0.json").read_text())["force_model"], "p")
        p = from_dict({"format": "needle-ompl/path", "start": r["start"], "segments": r["segments"]}, "rec")
        # the record's forces and length are those of its own segments
        assert r["peak_force"] == pytest.approx(force.bottleneck_cost(p.curvature, p.length, model), rel=1e-9)
        assert r["length"] == pytest.approx(p.total_length, rel=1e-9)
        tip = p.end_pose()[0]
        target = random_spheres_scene(0).target
        assert r["target_error"] == pytest.approx(float(np.linalg.norm(tip - target)), abs=1e-6)
        assert r["replans"] == len(r["replan_times"]) > 0
    assert summary["target_error"]["median"] == pytest.approx(np.median([r["target_error"] for r in recs]))
    assert (out / "paths.png").stat().st_size > 10_000
    html = tmp_path / "view.html"
    res = clirun.run("view", "--simulation", out, "--run", "1", "--html", html)
    assert res.returncode == 0, res.stderr
    assert "executed run 1" in html.read_text()
    res = clirun.run("view", "--simulation", out, "--run", "9", "--html", html)
    assert res.returncode == 2 and "no finished run 9" in res.stderr


@pytest.mark.slow
def test_killed_simulation_resumes_without_loss_or_duplicates(tmp_path):
    out = tmp_path / "sim"
    args = [*CLI, *SIM, "--runs", "8", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    wait_for_lines(out / "results.jsonl", 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    before = (out / "results.jsonl").read_bytes()
    assert 2 <= len(before.splitlines()) < 8
    with open(out / "results.jsonl", "ab") as fh:  # killed while writing a line
        fh.write(b'{"format": "needle-ompl/simulation-run", "sce')
    again = clirun.run(*SIM, "--runs", "8", "--workers", "1", "--out", out)
    assert again.returncode == 2 and "--resume" in again.stderr
    res = clirun.run(*SIM, "--runs", "8", "--workers", "2", "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert (out / "results.jsonl").read_bytes().startswith(before)
    runs = [r["run"] for r in _records(out)]
    assert sorted(runs) == list(range(8))
    assert json.loads((out / "summary.json").read_text())["runs"] == 8


@pytest.mark.parametrize("extra, flag", [
    (["--runs", "0"], "--runs"), (["--runs", "2", "--kappa-sd", "-0.1"], "--kappa-sd"),
    (["--runs", "2", "--sensor-sd", "nan"], "--sensor-sd"), (["--runs", "2", "--replan-every", "0"],
                                                              "--replan-every"),
    (["--runs", "2", "--cost", "length", "--plan", "x.json"], "--plan"),
])
@pytest.mark.slow
def test_bad_options_exit_2_with_one_line_and_write_nothing(tmp_path, extra, flag):
    out = tmp_path / "sim"
    res = clirun.run(*SIM, *extra, "--out", out)
    assert res.returncode == 2
    assert flag in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_scene_file_is_refused(tmp_path):
    res = clirun.run("simulate", tmp_path / "none.yaml", "--runs", "1", "--time", "1",
                     "--out", tmp_path / "sim")
    assert res.returncode == 2 and "scene file not found" in res.stderr
    assert not (tmp_path / "sim").exists()


def test_the_summary_line_flags_plans_above_the_shear_threshold():
    from needle_ompl.commands.simulate_cmd import above_shear_flag

    one = [{"scene": 0, "plan_max_force": 19.6, "f_shear": 17.6, "plan_p_damage": 0.7635}]
    assert above_shear_flag(one, 1) == ("; plan above the shear threshold: nominal peak 19.6 > median "
                                        "17.6 mN/mm, nominal P(damage) 76 %")
    two = [{**one[0], "scene": 11}, {**one[0], "scene": 15}]
    assert above_shear_flag(two, 20) == "; 2 of 20 plans above the shear threshold median (scenes 11, 15)"
    assert above_shear_flag([], 20) == above_shear_flag(None, 1) == ""
    # a resumed folder's older records carry no plan_p_damage (summarise gives None)
    assert above_shear_flag([{**one[0], "plan_p_damage": None}], 1).endswith("median 17.6 mN/mm")


def _replanned_at(problem, path, offset: float, depth: float = 60.0):
    """A filter loop driven with exact readings to ``depth`` mm (commands unhedged: the tip is
    on the plan), its estimate then moved ``offset`` mm across the plan's end tangent (the
    rest of the plan, moved with it, misses by ``offset``) and made certain, and replanned
    once: the outcome and the force model's bottleneck of the commanded prefix plus the rest of
    the plan it keeps."""
    u = Uncertainty(0.15, 0.1, 0.05, 0.3)
    ctl = Controller(problem, path, u, Loop(replan_every=1e9, local=True), np.random.default_rng(0))
    while ctl.depth < depth - 1e-9:
        cmd = ctl.command()
        p, R = arc_apply(ctl.pb, ctl.Rb, cmd.kappa * ctl.factor, cmd.phi, cmd.depth - ctl.depth)
        ctl.observe((p, R[:, 2]))
    ctl.filter.p = ctl.filter.p + offset * path.frames()[-1][1][:, 0]
    ctl.filter.P = np.eye(8) * 1e-10
    ctl._replan()
    assert ctl.miss_size == pytest.approx(offset, abs=0.02)
    done = np.array(ctl.commanded)
    rest = ctl.remaining_arcs()
    k = np.concatenate([done[:, 0] * ctl.factor, [a[0] for a in rest]])
    ell = np.concatenate([done[:, 2], [a[2] for a in rest]])
    return ctl.replans[-1].outcome, force.bottleneck_cost(k, ell, problem.params)


@pytest.mark.parametrize("offset", [0.4, 1.5])
def test_a_small_sure_miss_is_left_when_its_correction_would_pass_its_caps(sphere_case, monkeypatch,
                                                                           offset):
    """SMALL_MISS: a certain predicted miss of 0.4 mm at 100 mm whose correction cannot keep
    within SMALL_MISS_CAPS (here 0.5 x the plan's bottleneck) is left: the loop keeps its plan,
    whose cost by the force model is the plan's, where the loop without the rule corrects it;
    a 1.5 mm miss (over SMALL_MISS) is corrected either way, alike."""
    _, problem, path = sphere_case
    small = offset < controller_module.SMALL_MISS
    monkeypatch.setattr(controller_module, "HEDGE", 0.0)
    monkeypatch.setattr(controller_module, "SMALL_MISS_CAPS", (0.5,))
    outcome, cost = _replanned_at(problem, path, offset, 100.0)
    monkeypatch.setattr(controller_module, "SMALL_MISS", 0.0)
    outcome_without, cost_without = _replanned_at(problem, path, offset, 100.0)
    assert outcome_without == "corrected"
    if small:
        planned = force.bottleneck_cost(path.curvature, path.length, problem.params)
        assert outcome == "kept"
        assert cost == pytest.approx(planned, rel=1e-3)
    else:
        assert outcome == "corrected" and cost == pytest.approx(cost_without, rel=1e-12)
