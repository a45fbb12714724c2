"""The risk of a plan (``needle-ompl risk``, ``plan --risk-runs``, ``--cost risk``): CVaR against a
sorted-sample computation, zero noise against the plan's own bottleneck, the same executions as
``simulate`` on the same seeds, and bad input."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import lognorm, norm

from needle_ompl import params
from needle_ompl.cli import main
from needle_ompl.commands.noise_options import describe as describe_execution
from needle_ompl.simulation import risk_plan
from needle_ompl.simulation.risk import BLOCK_KEYS, KEYS, cvar, statistics

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "default.yaml"
NOISE = ["--kappa-sd", "0.15", "--kappa-noise", "0.1", "--phi-sd", "0.05", "--sensor-sd", "0.3"]


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    out = tmp_path_factory.mktemp("risk") / "plan.json"
    assert main(["plan", str(SCENE), "--time", "0.3", "--seed", "1", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("alpha", [0.5, 0.9, 0.95, 0.99])
def test_cvar_is_the_mean_of_the_worst_tail(alpha):
    rng = np.random.default_rng(3)
    for n in (1, 7, 20, 201):
        v = rng.lognormal(2.0, 0.4, n)
        worst = np.sort(v)[n - max(1, round((1 - alpha) * n + 0.4999999)):]
        assert cvar(v, alpha) == pytest.approx(worst.mean(), rel=1e-12)


def test_a_candidate_replaces_the_best_nominal_plan_only_on_a_sure_lead(monkeypatch):
    """pick: a candidate lower on every run replaces candidate 0; one lower only on its single
    worst run has the lower CVaR90 of 16 runs (the mean of the worst 2) but leads only in the
    resamples that draw that run, 1 - (15/16)^16 = 64 % of them, short of SURE_LEAD (90 %);
    identical candidates keep candidate 0."""
    rng = np.random.default_rng(3)
    base = rng.uniform(3.0, 6.0, 16)
    assert risk_plan.pick([base, base - 0.5], 0.9, np.random.default_rng(0)) == (1, 1.0)
    assert risk_plan.pick([base, base.copy()], 0.9, np.random.default_rng(0)) == (0, None)
    tail = base.copy()
    tail[np.argmax(tail)] -= 0.1
    assert cvar(tail) < cvar(base)
    index, lead = risk_plan.pick([base, tail], 0.9, np.random.default_rng(0))
    assert index == 0 and lead == pytest.approx(1 - (15 / 16) ** 16, abs=0.05)
    monkeypatch.setattr(risk_plan, "SURE_LEAD", lead - 0.02)
    assert risk_plan.pick([base, tail], 0.9, np.random.default_rng(0))[0] == 1


def test_statistics_against_numpy_and_the_log_normal_cdf():
    rng = np.random.default_rng(0)
    peaks, errors = rng.lognormal(2.5, 0.3, 50), rng.uniform(0, 1, 50)
    contacts = np.zeros(50, bool)
    contacts[:3] = True
    model = dataclasses.replace(params.PRESETS["shear-double"], f_shear_log_sd=0.2)
    block = statistics(peaks, errors, contacts, 0.9, model, 0)
    assert set(KEYS) <= set(block)
    assert block["peak_median"] == pytest.approx(np.median(peaks))
    assert block["peak_q90"] == pytest.approx(np.quantile(peaks, 0.9))
    assert block["cvar"] == pytest.approx(np.sort(peaks)[-5:].mean())
    assert block["cvar_ci"][0] <= block["cvar"] <= block["cvar_ci"][1]
    assert block["p_damage"] == pytest.approx(np.mean(norm.cdf(np.log(peaks / 17.6) / 0.2)))
    assert block["p_contact"] == pytest.approx(0.06)
    fixed = statistics(peaks, errors, contacts, 0.9, params.PRESETS["shear-double"], 0)
    assert fixed["p_damage"] == pytest.approx(np.mean(peaks > 17.6))


def test_zero_noise_gives_the_plans_own_bottleneck(planned, capsys):
    zero = ["--kappa-sd", "0", "--kappa-noise", "0", "--phi-sd", "0", "--sensor-sd", "0"]
    assert main(["risk", str(planned), "--runs", "3", *zero, "--workers", "1", "--json"]) == 0
    block = json.loads(capsys.readouterr().out)
    plan = json.loads(planned.read_text())
    for key in ("peak_median", "peak_q90", "cvar"):
        assert block[key] == pytest.approx(plan["max_force"], rel=1e-9)
    assert block["cvar_ci"] == pytest.approx([plan["max_force"]] * 2, rel=1e-9)
    assert block["p_damage"] == float(plan["max_force"] > 17.6)
    assert block["p_contact"] == 0.0 and block["target_error_q90"] < 1e-6


EXECUTIONS = {
    "defaults": ([], []),
    # the tree loop's replans stop at --replan-time of wall clock: a budget no replan reaches here
    # (they end on their counted extensions) makes its runs reproducible on a loaded machine
    "tree, explicit noise": (["--kappa-sd", "0.1", "--kappa-noise", "0", "--phi-sd", "0.02", "--sensor-sd",
                              "0.2", "--correction", "tree", "--replan-every", "6", "--replan-time", "30"],
                             None),
    "open loop, both spellings": (["--kappa-sd", "0.2", "--loop", "open"],
                                  ["--kappa-sd", "0.2", "--open-loop"]),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXECUTIONS))
def test_risk_and_simulate_plan_execute_the_same_runs(planned, tmp_path, capsys, name):
    """``risk --seed 7`` and ``simulate --plan --seed 7`` with the same options (none: the shared
    defaults) execute the same runs: run for run the same peak and target error."""
    risk_args, sim_args = EXECUTIONS[name]
    sim_args = risk_args if sim_args is None else sim_args
    runs = "2" if "tree" in name else "3"
    assert main(["risk", str(planned), "--runs", runs, "--seed", "7", *risk_args, "--workers", "2",
                 "--json"]) == 0
    block = json.loads(capsys.readouterr().out)
    out = tmp_path / "sim"
    assert main(["simulate", str(SCENE), "--plan", str(planned), "--runs", runs, "--seed", "7", *sim_args,
                 "--workers", "1", "--out", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    recs = sorted((json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()),
                  key=lambda r: r["run"])
    assert np.allclose(block["peaks"], [r["peak_force"] for r in recs], rtol=1e-9, atol=1e-9)
    assert np.allclose(block["target_errors"], [r["target_error"] for r in recs], rtol=1e-9, atol=1e-9)
    assert block["p_contact"] == pytest.approx(np.mean([r["contact"] for r in recs]))
    # both name what ran, alike: the risk block and summary.json, the two summary lines
    summary = json.loads((out / "summary.json").read_text())
    assert summary["noise"] == block["noise"]
    assert describe_execution(block["noise"]) in line and line.endswith(describe_execution(block["noise"]))
    if name == "defaults":
        assert block["noise"] == {"kappa_sd": 0.15, "kappa_noise": 0.1, "phi_sd": 0.05, "sensor_sd": 0.3,
                                  "loop": "closed", "correction": "local", "replan_every": 10.0,
                                  "replan_time": 0.1, "estimator": None, "seed": 7}


def test_plan_risk_runs_writes_the_block(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", str(SCENE), "--time", "0.3", "--risk-runs", "3", *NOISE, "--workers", "1",
                 "--out", str(out)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("risk:"))
    block = json.loads(out.read_text())["risk"]
    assert set(BLOCK_KEYS) <= set(block) and block["runs"] == 3 and block["noise"]["loop"] == "closed"
    assert line.endswith("noise: kappa-sd 0.15 kappa-noise 0.1 phi-sd 0.05 sensor-sd 0.3; "
                         "controller: local correction every 10 mm")


@pytest.mark.parametrize(("args", "names"), [
    (["--alpha", "1.5"], "--alpha"), (["--alpha", "0"], "--alpha"), (["--runs", "0"], "--runs"),
    (["--kappa-sd", "-0.1"], "--kappa-sd"), (["--sensor-sd", "nan"], "--sensor-sd"),
    (["--replan-every", "0"], "--replan-every")])
def test_bad_risk_options_exit_2_naming_the_option(planned, tmp_path, capsys, args, names):
    assert main(["risk", str(planned), *args]) == 2
    assert names in capsys.readouterr().err
    # the same options on plan --risk-runs: nothing planned, nothing written
    out = tmp_path / "p.json"
    plan_args = ["--risk-runs", "0"] if args[0] == "--runs" else ["--risk-runs", "3", *args]
    assert main(["plan", str(SCENE), "--time", "0.2", *plan_args, "--out", str(out)]) == 2
    assert ("--risk-runs" if args[0] == "--runs" else names) in capsys.readouterr().err
    assert not out.exists()


def test_a_plan_whose_scene_is_missing_or_different_is_refused(planned, tmp_path, capsys):
    body = json.loads(planned.read_text())
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({**body, "scene": {**body["scene"], "source": str(tmp_path / "no.yaml")}}))
    assert main(["risk", str(missing), "--runs", "2"]) == 2
    assert "not found" in capsys.readouterr().err
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps({**body, "scene": {**body["scene"], "target": [0.0, 0.0, 50.0]}}))
    assert main(["risk", str(moved), "--runs", "2"]) == 2
    assert "scene.target" in capsys.readouterr().err
    log_sd = tmp_path / "bad_params.json"
    log_sd.write_text(json.dumps({**params.PRESETS["shear-double"].to_dict(), "f_shear_log_sd": 0.0}))
    assert main(["risk", str(planned), "--runs", "2", "--params", str(log_sd)]) == 2
    assert "f_shear_log_sd" in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_checks_its_plan_before_making_the_folder(planned, tmp_path, capsys):
    bad = tmp_path / "truncated.json"
    bad.write_text(planned.read_text()[:200])
    for plan_file in (bad, SCENE):
        out = tmp_path / f"sim_{plan_file.stem}"
        assert main(["simulate", str(SCENE), "--plan", str(plan_file), "--runs", "1", "--out", str(out)]) == 2
        assert not out.exists()
    capsys.readouterr()
    # the corrected command runs, and --plan needs no --time
    out = tmp_path / "sim_ok"
    assert main(["simulate", str(SCENE), "--plan", str(planned), "--runs", "1", "--workers", "1",
                 "--out", str(out)]) == 0
    assert (out / "results.jsonl").exists()


def test_the_viewer_legend_names_the_risk_block():
    from needle_ompl.viz.colours import legend_png, risk_summary

    block = {"runs": 200, "alpha": 0.9, "cvar": 12.345, "p_damage": 0.012, "target_error_q90": 0.61}
    text = risk_summary({"risk": block})
    assert text == "executed x200: CVaR90 12.3 mN/mm, P(damage) 1.2 %, error q90 0.61 mm"
    assert risk_summary({}) == ""
    plain, _ = legend_png([("force", (10, 20, 30), "peak 5 mN/mm")], [])
    with_risk, _ = legend_png([("force", (10, 20, 30), f"peak 5 mN/mm; {text}")], [])
    assert plain != with_risk


@pytest.mark.slow
def test_experiment_takes_the_risk_objective_as_a_third_arm(tmp_path):
    out = tmp_path / "study"
    assert main(["experiment", "scene", str(SCENE), "--runs", "1", "--time", "0.3", "--risk",
                 "--workers", "1", "--out", str(out)]) == 0
    recs = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(r["objective"] for r in recs) == ["force", "length", "risk"]
    risk = next(r for r in recs if r["objective"] == "risk")
    ranking, lead = risk["stats"]["ranking"], risk["stats"]["ranking_lead"]
    # the chosen plan is the candidate of least executed CVaR if its lead over the best nominal
    # plan (the first) is sure, else the best nominal plan
    if ranking:
        least = min(ranking, key=lambda c: c["cvar"])
        sure = least is ranking[0] or lead >= risk_plan.SURE_LEAD
        assert (lead is None) == (least is ranking[0])
        chosen = least if sure else ranking[0]
        assert risk["max_force"] == pytest.approx(chosen["max_force"], rel=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["risk"]["solved"] == 1


@pytest.fixture(scope="module")
def above_shear(tmp_path_factory):
    """A scene whose shear threshold median (log-sd 0.2) lies at 0.8x a plan's bottleneck, and that
    plan made on it (the same seed and iterations give the same plan: the threshold does not
    steer the search), with what ``plan`` printed on stderr."""
    folder = tmp_path_factory.mktemp("shear")
    budget = ["--iterations", "3000", "--threads", "1", "--seed", "2"]
    first = folder / "first.json"
    assert main(["plan", str(SCENE), *budget, "--out", str(first)]) == 0
    peak = json.loads(first.read_text())["max_force"]
    body = yaml.safe_load(SCENE.read_text())
    body["force_model"] = {**params.PRESETS["shear-double"].to_dict(), "f_shear": 0.8 * peak,
                           "f_shear_log_sd": 0.2}
    scene = folder / "low_shear.yaml"
    scene.write_text(yaml.safe_dump(body))
    plan = folder / "plan.json"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["plan", str(scene), *budget, "--out", str(plan)]) == 0
    return scene, plan, 0.8 * peak, err.getvalue()


def test_a_plan_above_the_shear_threshold_says_so(above_shear, planned, tmp_path, capsys):
    scene, plan_file, median, stderr = above_shear
    plan = json.loads(plan_file.read_text())
    cdf = float(lognorm.cdf(plan["max_force"], s=0.2, scale=median))
    assert plan["max_force"] > median and 0.5 < cdf < 1.0
    assert plan["nominal_p_damage"] == pytest.approx(cdf, rel=1e-9)
    warnings = [x for x in stderr.splitlines() if x.strip()]
    assert warnings == [f"warning: plan above the shear threshold: nominal peak {plan['max_force']:.1f} > "
                        f"median {median:.1f} mN/mm, nominal P(damage) {100 * cdf:.0f} %"]
    # a plan below it: no flag, its nominal P(damage) the step of a threshold without log-sd
    below = json.loads(planned.read_text())
    assert below["nominal_p_damage"] == float(below["max_force"] > 17.6) == 0.0
    # risk reads a plan without the field (older files) and flags it from its own bottleneck
    old = tmp_path / "old.json"
    old.write_text(json.dumps({k: v for k, v in plan.items() if k != "nominal_p_damage"}))
    quick = ["--runs", "2", "--loop", "open", "--workers", "1"]
    assert main(["risk", str(old), *quick, "--json"]) == 0
    block = json.loads(capsys.readouterr().out)
    assert block["nominal_peak"] == pytest.approx(plan["max_force"], rel=1e-9)
    assert block["f_shear"] == pytest.approx(median)
    assert block["nominal_p_damage"] == pytest.approx(cdf, rel=1e-9)
    assert main(["risk", str(plan_file), *quick]) == 0
    assert capsys.readouterr().out.strip().endswith(warnings[0].removeprefix("warning: "))
    out = tmp_path / "sim"
    assert main(["simulate", str(scene), "--plan", str(plan_file), *quick[:-2], "--workers", "1",
                 "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[0].endswith(warnings[0].removeprefix("warning: "))
    above = json.loads((out / "summary.json").read_text())["plans_above_shear"]
    assert [a["scene"] for a in above] == [0]
    assert above[0]["plan_max_force"] == pytest.approx(plan["max_force"], rel=1e-9)
    assert above[0]["plan_p_damage"] == pytest.approx(cdf, rel=1e-9)
