"""`needle-ompl bench-data` then `needle-ompl fit`: the JSON contract, figures and bad input."""

from __future__ import annotations

import json

import clirun
import pytest

from needle_ompl import params
from needle_ompl.cli import main

TRUTH = {"model": "double", "kappa_max": 0.02, "F_p_rot": 80, "F_p_norot": 170, "mu_rot": 0.2,
         "mu_norot": 0.25, "f_c": 48, "f_shear": 12}
EXAMPLE_PATH = {"segments": [{"length": 40, "curvature": 0.02, "bend_angle": 0.3},
                             {"length": 30, "curvature": 0.0, "bend_angle": 0}]}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    truth = root / "truth.json"
    truth.write_text(json.dumps(TRUTH))
    out = root / "runs"
    assert main(["bench-data", "--runs", "14", "--seed", "3", "--params", str(truth), "--out", str(out)]) == 0
    return out, truth


def test_bench_data_says_synthetic(bench, capsys, tmp_path):
    out, truth = bench
    files = sorted(out.glob("gel_*.json"))
    assert len(files) == 14
    assert all(json.loads(f.read_text())["synthetic"] for f in files)
    assert "SYNTHETIC" in (out / "README.txt").read_text()
    manifest = json.loads((out / "bench-manifest.json").read_text())
    assert manifest["synthetic"] and manifest["params"]["F_p_norot"] == 170
    # rerunning into a bench folder replaces it; its text and JSON output say synthetic
    again = tmp_path / "again"
    assert main(["bench-data", "--runs", "2", "--params", str(truth), "--out", str(again)]) == 0
    assert "SYNTHETIC" in capsys.readouterr().out
    assert main(["bench-data", "--runs", "3", "--params", str(truth), "--out", str(again), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["synthetic"] is True and obj["runs"] == 3 and len(list(again.glob("gel_*.json"))) == 3


@pytest.mark.parametrize(("method", "model"), [("force", "double"), ("shear", "single")])
def test_fit_json_contract(bench, tmp_path, method, model):
    out, _ = bench
    pfile = tmp_path / "p.json"
    r = clirun.run("fit", out, "--method", method, "--model", model, "--train-fraction", "0.5", "--seed", "1",
                   "--out", pfile, "--json", "--permutations", "999")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert {"params", "tau_D", "p_value", "train_runs"} <= set(obj)
    assert len(obj["train_runs"]) == 7 and obj["synthetic_data"] is True
    assert obj["params"]["model"] == model and obj["params"]["f_shear"] > 0
    assert obj["tau_D"] > 0.8 and 0 < obj["p_value"] <= 0.01
    # the parameter file is the force command's form, and the force command takes it
    p = params.load(pfile)
    assert p.to_dict() == obj["params"]
    path = tmp_path / "path.json"
    path.write_text(json.dumps(EXAMPLE_PATH))
    r = clirun.run("force", path, "--params", pfile, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["model"] == obj["params"]


def test_report_writes_the_figures(bench, tmp_path, capsys):
    out, _ = bench
    rep = tmp_path / "rep"
    code = main(["fit", str(out), "--method", "force", "--model", "single", "--out", str(tmp_path / "p.json"),
                 "--report", str(rep), "--study-sizes", "1,3", "--study-repeats", "2", "--workers", "1"])
    assert code == 0
    text = capsys.readouterr().out
    assert "tau_D" in text and "erratum" in text and "SYNTHETIC" in text
    for name in ("model_forces.png", "correlation.png", "multifit_tau.png"):
        assert (rep / name).read_bytes()[:4] == b"\x89PNG"
    report = json.loads((rep / "report.json").read_text())
    assert report["study"]["sizes"] == [1, 3] and len(report["study"]["median_tau_D"]) == 2


def _bad(capsys, argv, out_file, needle):
    assert main(argv) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and needle in cap.err and len(cap.err.strip().splitlines()) == 1
    assert not out_file.exists()


def test_bad_input_exits_2_with_nothing_written(bench, tmp_path, capsys):
    out, truth = bench
    p = tmp_path / "p.json"
    base = ["--method", "force", "--model", "single", "--out", str(p)]
    _bad(capsys, ["fit", str(tmp_path / "nope"), *base], p, "no such file")
    bad = tmp_path / "bad"
    bad.mkdir()
    run = json.loads((out / "gel_000.json").read_text())
    run["segments"][1]["rotation"] = "wobbling"
    (bad / "x.json").write_text(json.dumps(run))
    _bad(capsys, ["fit", str(bad), *base], p, "segments[1].rotation")
    _bad(capsys, ["fit", str(out), *base, "--train-fraction", "0"], p, "--train-fraction")
    unlabelled = tmp_path / "unlabelled"
    unlabelled.mkdir()
    run = json.loads((out / "gel_000.json").read_text())
    run["shear_depth"] = None
    (unlabelled / "x.json").write_text(json.dumps(run))
    _bad(capsys, ["fit", str(unlabelled), "--method", "shear", "--model", "double", "--out", str(p)], p,
         "shear_depth")
    no_shear = tmp_path / "t.json"
    no_shear.write_text(json.dumps({k: v for k, v in TRUTH.items() if k != "f_shear"}))
    target = tmp_path / "never"
    _bad(capsys, ["bench-data", "--runs", "2", "--params", str(no_shear), "--out", str(target)], target,
         "f_shear")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    assert main(["bench-data", "--runs", "2", "--params", str(truth), "--out", str(foreign)]) == 2
    assert [f.name for f in foreign.iterdir()] == ["keep.txt"]
