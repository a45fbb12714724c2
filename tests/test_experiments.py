"""The study runner: results, summary, kill/resume, Ctrl-C, Dask, bad input, the analysis."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import clirun
import numpy as np
import pytest
from jobfiles import wait_for_lines

from needle_ompl import force
from needle_ompl.params import resolve
from needle_ompl.path import from_dict
from needle_ompl.studies.analysis import best_at, summarise
from needle_ompl.studies.experiments import RESULTS, Study, run_study
from needle_ompl.viz.browser import as_foreground_job

CLI = [sys.executable, "-m", "needle_ompl.cli"]


def _records(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / RESULTS).read_text().splitlines()]


def _study(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return clirun.run("experiment", *args, "--out", folder)


@pytest.fixture(scope="module")
def spheres_study(tmp_path_factory) -> Path:
    """A finished study of three sphere scenes, 0.5 s per run, on two workers."""
    out = tmp_path_factory.mktemp("study") / "study"
    res = _study(out, "spheres", "--envs", "3", "--time", "0.5", "--workers", "2")
    assert res.returncode == 0, res.stderr
    return out


@pytest.mark.slow
def test_study_summary_matches_an_independent_recount(spheres_study, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(spheres_study, out)  # the report below rewrites the summary
    recs = _records(out)
    assert sorted((r["scene"], r["objective"]) for r in recs) == [(i, o) for i in range(3)
                                                                  for o in ("force", "length")]
    by = {(r["scene"], r["objective"]): r for r in recs}
    fr, lr = [], []
    for i in range(3):
        f, g = by[i, "force"], by[i, "length"]
        assert f["seed"] == g["seed"] == i
        for r in (f, g):
            if r["solved"]:
                # the recorded cost and length are those of the recorded segments
                model = resolve(r["force_model"], "record")
                p = from_dict({**r, "format": "needle-ompl/path"}, "record", kappa_max=model.kappa_max)
                assert r["max_force"] == pytest.approx(force.bottleneck_cost(p.curvature, p.length, model),
                                                       rel=1e-9)
                assert r["length"] == pytest.approx(float(np.sum(p.length)), rel=1e-12)
                costs = [e["max_force"] if r["objective"] == "force" else e["length"] for e in r["trace"]]
                assert all(b < a for a, b in zip(costs, costs[1:], strict=False))
        if f["solved"] and g["solved"]:
            # same seed -> same first solution (the paper's protocol), as the search found it
            assert f["stats"]["first_solution"] == g["stats"]["first_solution"]
            assert f["stats"]["first_solution"]["max_force"] == f["trace"][0]["refinement"]["before"]
            fr.append(g["max_force"] / f["max_force"])
            lr.append(f["length"] / g["length"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["envs"] == 3 and summary["solved"] == len(fr)
    for key, vals in (("force_ratio", fr), ("length_ratio", lr)):
        s = summary[key]
        assert set(s) >= {"mean", "std", "median", "q25", "q75"}
        if vals:
            assert s["mean"] == pytest.approx(np.mean(vals))
            assert s["median"] == pytest.approx(np.median(vals))
            assert s["q25"] == pytest.approx(np.quantile(vals, 0.25))
            assert s["q75"] == pytest.approx(np.quantile(vals, 0.75))
    if fr:
        assert (out / "ratios.png").stat().st_size > 10_000
        assert (out / "example.png").stat().st_size > 10_000
    # the report regenerates the same summary from the results alone
    (out / "summary.json").unlink()
    rep = clirun.run("experiment", "report", out)
    assert rep.returncode == 0, rep.stderr
    assert json.loads((out / "summary.json").read_text())["force_ratio"] == summary["force_ratio"]


@pytest.mark.slow
def test_killed_study_resumes_without_loss_or_duplicates(tmp_path):
    out = tmp_path / "study"
    args = [*CLI, "experiment", "spheres", "--envs", "4", "--time", "0.4", "--workers", "1",
            "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    wait_for_lines(out / RESULTS, 3, proc, timeout=120)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    before = (out / RESULTS).read_bytes()
    done_before = len(before.splitlines())
    assert 3 <= done_before < 8
    # a run torn in the middle of its line (killed while writing) is redone, not half-read
    with open(out / RESULTS, "ab") as fh:
        fh.write(b'{"format": "needle-ompl/study-run", "scene": 3, "obj')
    again = _study(out, "spheres", "--envs", "4", "--time", "0.4", "--workers", "1")
    assert again.returncode == 2 and "--resume" in again.stderr
    res = _study(out, "spheres", "--envs", "4", "--time", "0.4", "--workers", "2", "--resume")
    assert res.returncode == 0, res.stderr
    after = (out / RESULTS).read_bytes()
    assert after.startswith(before)  # finished runs untouched
    keys = [(r["scene"], r["objective"]) for r in _records(out)]
    assert len(keys) == len(set(keys)) == 8


@pytest.mark.slow
def test_ctrl_c_keeps_finished_runs_and_exits_130(tmp_path):
    out = tmp_path / "study"
    args = [*CLI, "experiment", "spheres", "--envs", "5", "--time", "0.5", "--workers", "1",
            "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=as_foreground_job)
    wait_for_lines(out / RESULTS, 2, proc, timeout=120)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    recs = _records(out)
    assert 2 <= len(recs) < 10
    assert not any(r["interrupted"] for r in recs)
    assert all(r["stats"]["wall_time"] >= 0.5 for r in recs)  # only whole runs are recorded


@pytest.mark.slow
def test_study_on_a_dask_local_cluster(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        recs = run_study(Study("spheres", 2, 0.3, seed=5), tmp_path / "dask",
                         scheduler=cluster.scheduler_address, progress=False)
    assert sorted((r["scene"], r["objective"]) for r in recs) == [(0, "force"), (0, "length"),
                                                                  (1, "force"), (1, "length")]
    assert {r["seed"] for r in recs} == {5, 6}
    assert len(_records(tmp_path / "dask")) == 4


@pytest.mark.parametrize("args, field", [
    (["spheres", "--envs", "2", "--time", "-1"], "--time"),
    (["spheres", "--envs", "0", "--time", "1"], "--envs"),
    (["spheres", "--envs", "2", "--time", "nan"], "--time"),
    (["scene", "missing.yaml", "--runs", "2", "--time", "1"], "missing.yaml"),
])
def test_bad_study_options_fail_in_one_line(tmp_path, args, field):
    res = _study(tmp_path / "s", *args)
    assert res.returncode == 2
    assert res.stdout == "" and len(res.stderr.strip().splitlines()) == 1 and field in res.stderr
    assert not (tmp_path / "s" / RESULTS).exists()


@pytest.mark.slow
def test_resume_refuses_a_different_study(spheres_study, tmp_path):
    out = tmp_path / "s"
    shutil.copytree(spheres_study, out)
    before = (out / RESULTS).read_bytes()
    res = _study(out, "spheres", "--envs", "3", "--time", "0.3", "--workers", "1", "--resume")
    assert res.returncode == 2 and "time" in res.stderr
    assert (out / RESULTS).read_bytes() == before


def _rec(scene, objective, trace):
    return {"scene": scene, "objective": objective, "solved": bool(trace),
            "trace": [{"time": t, "max_force": f, "length": L} for t, f, L in trace]}


def test_analysis_over_time_uses_the_plan_each_planner_had_then():
    recs = [
        _rec(0, "force", [(0.01, 10.0, 100.0), (1.0, 5.0, 101.0)]),
        _rec(0, "length", [(0.01, 10.0, 100.0), (2.0, 12.0, 99.0)]),
        _rec(1, "force", [(0.5, 4.0, 120.0)]),
        _rec(1, "length", [(0.5, 4.0, 120.0)]),
        _rec(2, "force", []),
        _rec(2, "length", [(0.1, 3.0, 90.0)]),
    ]
    s = summarise(recs, 3, 10.0)
    assert s["solved"] == 2 and s["solved_force"] == 2 and s["solved_length"] == 3
    fr = [12.0 / 5.0, 1.0]
    lr = [101.0 / 99.0, 1.0]
    assert s["force_ratio"]["mean"] == pytest.approx(np.mean(fr))
    assert s["force_ratio"]["std"] == pytest.approx(np.std(fr, ddof=1))
    assert s["length_ratio"]["median"] == pytest.approx(np.median(lr))
    for row in s["over_time"]:
        t = row["time"]
        expect = []
        if t >= 0.01:
            f = best_at(recs[0]["trace"], t)
            g = best_at(recs[1]["trace"], t)
            expect.append(g["max_force"] / f["max_force"])
        if t >= 0.5:
            expect.append(1.0)
        assert row["force_ratio"]["count"] == len(expect)
        if expect:
            assert row["force_ratio"]["median"] == pytest.approx(np.median(expect))
    assert s["over_time"][-1]["time"] == pytest.approx(10.0)
    assert math.isfinite(s["length_ratio"]["t_test_mean_eq_1"]["p_value"])


def test_a_straight_force_plan_has_no_ratio_and_is_counted_apart():
    recs = [_rec(0, "force", [(0.1, 0.0, 80.0)]), _rec(0, "length", [(0.1, 0.0, 80.0)]),
            _rec(1, "force", [(0.2, 2.0, 90.0)]), _rec(1, "length", [(0.3, 6.0, 89.0)])]
    for r in recs:
        r["max_force"] = r["trace"][-1]["max_force"]
    s = summarise(recs, 2, 1.0)
    assert s["zero_force"] == 1 and s["force_ratio"]["count"] == 1
    assert s["force_ratio"]["max"] == pytest.approx(3.0) and s["force_ratio"]["min"] == pytest.approx(3.0)


def test_the_example_of_a_study_whose_force_plans_are_straight_is_the_median_length_ratio():
    """Straight force plans (0 mN/mm) have no force ratio: the example falls back to the scene
    of the median length ratio, and scenes with a pressing force plan take precedence."""
    from needle_ompl.viz.study_figures import example_record_pair

    def rec(scene, objective, force, length):
        return {"scene": scene, "objective": objective, "solved": True, "max_force": force, "length": length}

    straight = [r for i, (a, b) in enumerate([(60.0, 60.0), (61.0, 60.0), (63.0, 60.0)])
                for r in (rec(i, "force", 0.0, a), rec(i, "length", 0.5, b))]
    f, g = example_record_pair(straight)
    assert f["scene"] == 1 and g["scene"] == 1
    pressing = [*straight, rec(7, "force", 1.0, 70.0), rec(7, "length", 3.0, 69.0)]
    f, _ = example_record_pair(pressing)
    assert f["scene"] == 7
