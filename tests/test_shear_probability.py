"""The shear threshold's distribution: censored maximum likelihood against a brute-force grid,
recovery of a known spread from synthetic bench runs, the parameter file and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import lognorm, norm

from needle_ompl import params
from needle_ompl.cli import main
from needle_ompl.errors import InputError
from needle_ompl.fitting import rundata
from needle_ompl.fitting.gelbench import BenchConfig, simulate_run
from needle_ompl.fitting.shear_probability import (
    censored_mle,
    fit_shear_probability,
    log_likelihood,
    p_damage,
    thresholds,
)


def _sample(rng, n, median, s, censor_at):
    """Log-normal thresholds, right-censored at per-run peaks ``censor_at``."""
    t = median * np.exp(s * rng.standard_normal(n))
    censored = t > censor_at
    return np.where(censored, censor_at, t), censored


def test_log_likelihood_against_scipy_densities():
    rng = np.random.default_rng(0)
    x, c = _sample(rng, 40, 17.0, 0.3, rng.uniform(12, 25, 40))
    m, s = 16.0, 0.25
    ref = (lognorm.logpdf(x[~c], s, scale=m).sum() + lognorm.logsf(x[c], s, scale=m).sum())
    assert log_likelihood(math.log(m), math.log(s), x, c) == pytest.approx(ref, rel=1e-12)


def test_censored_mle_is_the_maximum_of_a_brute_force_grid():
    rng = np.random.default_rng(1)
    x, c = _sample(rng, 35, 17.6, 0.2, rng.uniform(14, 24, 35))
    assert 3 <= c.sum() <= 30
    median, s = censored_mle(x, c)
    lm = np.linspace(math.log(median) - 0.1, math.log(median) + 0.1, 201)
    ls = np.linspace(math.log(s) - 0.3, math.log(s) + 0.3, 201)
    grid = np.array([[log_likelihood(a, b, x, c) for b in ls] for a in lm])
    i, j = np.unravel_index(np.argmax(grid), grid.shape)
    assert math.log(median) == pytest.approx(lm[i], abs=2 * (lm[1] - lm[0]))
    assert math.log(s) == pytest.approx(ls[j], abs=2 * (ls[1] - ls[0]))
    assert log_likelihood(math.log(median), math.log(s), x, c) >= grid.max() - 1e-9
    # ignoring the censoring would bias the median low: the censored runs' thresholds are larger
    naive = math.exp(np.log(x[~c]).mean())
    assert median > naive


def test_p_damage_is_the_log_normal_cdf():
    assert p_damage(17.6, 17.6, 0.2) == pytest.approx(0.5)
    assert p_damage(20.0, 17.6, 0.2) == pytest.approx(norm.cdf(math.log(20 / 17.6) / 0.2), rel=1e-12)
    p = params.PRESETS["shear-double"]
    assert p.p_damage(17.0) == 0.0 and p.p_damage(18.0) == 1.0  # a fixed threshold
    with_sd = params.ForceParams.double(0.02, 82.8, 171.4, 0.232, 0.248, 47.7, 17.6)
    import dataclasses
    with_sd = dataclasses.replace(with_sd, f_shear_log_sd=0.2)
    assert with_sd.p_damage(20.0) == pytest.approx(p_damage(20.0, 17.6, 0.2))


def _bench_runs(seed: int, n: int, log_sd: float, truth: params.ForceParams):
    cfg = BenchConfig(kappa_sd=0.0, label_sd=0.0, threshold_sd=log_sd)
    rng = np.random.default_rng(seed)
    return [simulate_run(truth, cfg, rng, f"gel_{i:03d}") for i in range(n)]


@pytest.mark.slow
def test_recovers_a_known_log_sd_from_35_bench_runs():
    """Known force model, thresholds drawn with log-sd 0.2: the fitted log-sd is within 20 % at
    the paper's 35 runs (median over ten benches: one bench's own sample spread varies by about
    s / sqrt(2 n) = 12 %), and the thresholds it sees are (nearly all) the bench's true ones."""
    truth = params.PRESETS["shear-double"]
    errors = []
    for seed in range(10):
        runs = _bench_runs(seed, 35, 0.2, truth)
        res = fit_shear_probability(runs, "double", truth)
        errors.append(res.params.f_shear_log_sd / 0.2 - 1.0)
        x, c = thresholds(runs, truth)
        true_t = np.array([r.metadata["true_shear_threshold"] for r in runs])
        # the bench shears on the instantaneous rotation state, the model on the tip segment's
        # set: on duty-cycled tips they differ a little
        assert np.median(np.abs(x[~c] / true_t[~c] - 1.0)) < 0.01
    assert abs(float(np.median(errors))) <= 0.2


def test_errors_name_the_problem():
    with pytest.raises(InputError, match="no run sheared"):
        censored_mle(np.array([10.0, 12.0]), np.array([True, True]))
    with pytest.raises(InputError, match="f_shear_log_sd"):
        params.from_dict({**params.PRESETS["shear-single"].to_dict(), "f_shear_log_sd": 0.0}, "p.json")
    with pytest.raises(InputError, match="f_shear_log_sd"):
        params.from_dict({**params.PRESETS["shear-single"].to_dict(), "f_shear_log_sd": -0.1}, "p.json")


def test_cli_fit_shear_probability_writes_the_distribution(tmp_path, capsys):
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(params.PRESETS["shear-double"].to_dict()))
    runs = tmp_path / "runs"
    assert main(["bench-data", "--runs", "20", "--seed", "2", "--params", str(truth),
                 "--threshold-sd", "0.15", "--out", str(runs)]) == 0
    capsys.readouterr()
    out = tmp_path / "fit.json"
    assert main(["fit", str(runs), "--method", "shear-probability", "--model", "double",
                 "--params", str(truth), "--out", str(out), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    p = params.load(out)
    assert p.f_shear == pytest.approx(obj["params"]["f_shear"]) and p.f_shear_log_sd > 0
    # the force model is the one given; the distribution matches a fit in Python
    direct = fit_shear_probability(rundata.load_runs([str(runs)]), "double", params.load(truth))
    assert p.F_p_norot == 171.4 and p.f_shear_log_sd == pytest.approx(direct.params.f_shear_log_sd)
    # --params only goes with shear-probability; a wrong model is named
    assert main(["fit", str(runs), "--method", "force", "--model", "double", "--params", str(truth),
                 "--out", str(tmp_path / "no.json")]) == 2
    assert main(["fit", str(runs), "--method", "shear-probability", "--model", "single",
                 "--params", str(truth), "--out", str(tmp_path / "no.json")]) == 2
    assert not (tmp_path / "no.json").exists()
