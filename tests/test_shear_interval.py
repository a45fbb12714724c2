"""The interval-censored, depth-marginalised shear-threshold likelihood against an independent
brute force: each run's running peak f_perp from scipy's solve_ivp on dn/ds = -mu (f_c + kappa n)
(not the closed form), and each run's probability by quadrature over the threshold's distribution
(not over depth cells); the MLE against the brute-force grid's argmax; recovery on bench data
whose runs shear both at jumps of the peak and between them; the bench's jump count; bad input."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import norm

from needle_ompl import params
from needle_ompl.cli import main
from needle_ompl.fitting import gelbench, rundata
from needle_ompl.fitting.depth_likelihood import log_likelihood, run_terms
from needle_ompl.fitting.peak_curve import peak_curve
from needle_ompl.fitting.shear_probability import (
    censored_mle,
    fit_shear_probability,
    fit_threshold,
    thresholds,
)

TRUTH = dataclasses.replace(params.PRESETS["shear-double"], f_shear=20.0)
ODE_STEP = 0.02
"""mm between the brute force's tip positions."""


def ode_running_peak(run: rundata.Run, p: params.ForceParams) -> tuple[np.ndarray, np.ndarray]:
    """Tip depths (twins at joins: the shape just before, then just after) and the running max of
    each shape's peak f_perp, integrating the ODE tip to base numerically for every shape."""
    kap, ell = run.curvature(), run.length
    bounds = np.concatenate([[0.0], np.cumsum(ell)])
    tips = [(k, u) for k in range(kap.size)
            for u in np.linspace(0.0, ell[k], max(2, math.ceil(ell[k] / ODE_STEP) + 1))]
    seg = np.array([k for k, _ in tips])
    u = np.array([x for _, x in tips])
    peak = np.zeros(u.size)
    kmax = p.kappa_max
    for track, F_p, mu in (("rot", p.F_p_rot, p.mu_rot), ("norot", p.F_p_norot, p.mu_norot)):
        if p.is_single and track == "norot":
            continue
        uses = kap[seg] <= 0.9 * kmax if track == "rot" else kap[seg] >= 0.1 * kmax
        if p.is_single:
            uses = np.ones(u.size, bool)
        n = np.full(u.size, np.nan)
        best = np.zeros(u.size)
        for k in range(kap.size):      # inside the tip segment: v = distance back from the tip
            sel = uses & (seg == k)
            if not sel.any():
                continue
            sol = solve_ivp(lambda v, y, k=k, mu=mu: mu * (p.f_c + kap[k] * y), (0.0, ell[k]), [F_p],
                            dense_output=True, rtol=1e-11, atol=1e-9)
            n[sel] = sol.sol(u[sel])[0]
            best[sel] = kap[k] * n[sel]
        for j in range(kap.size - 2, -1, -1):   # every full segment behind the tip, base-ward
            sel = uses & (seg > j)
            if not sel.any():
                continue
            s_eval = np.linspace(bounds[j + 1], bounds[j], 5)
            sol = solve_ivp(lambda s, y, j=j, mu=mu: -mu * (p.f_c + kap[j] * y), (bounds[j + 1], bounds[j]),
                            n[sel], t_eval=s_eval, rtol=1e-11, atol=1e-9)
            n[sel] = sol.y[:, -1]
            best[sel] = np.maximum(best[sel], kap[j] * sol.y.max(axis=1))
        peak = np.where(uses, np.maximum(peak, best), peak)
    return bounds[seg] + u, np.maximum.accumulate(peak)


def brute_log_p(run: rundata.Run, depth: np.ndarray, m_run: np.ndarray, median: float, s: float,
                z_points: int = 400_001) -> float:
    """ln P(this run's outcome) by quadrature over the threshold T = median e^(s z), z ~ N(0, 1):
    the shearing depth D(T) = first depth where the running peak exceeds T (linear between the
    brute force's tip positions, constant across a jump), the label's density phi_sd(l - D)."""
    z = np.linspace(-12.0, 12.0, z_points)
    t = median * np.exp(s * z)
    never = t >= m_run[-1]
    i = np.clip(np.searchsorted(m_run, t, side="right"), 0, m_run.size - 1)
    prev = np.maximum(i - 1, 0)
    gap = m_run[i] - m_run[prev]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(gap > 0, (t - m_run[prev]) / gap, 0.0)
    d = np.where(i == 0, depth[0], depth[prev] + frac * (depth[i] - depth[prev]))
    dz = z[1] - z[0]
    if run.shear_depth is None:
        return math.log(np.trapezoid(np.where(never, norm.pdf(z), 0.0), dx=dz))
    sd = run.depth_sd
    if sd == 0.0:
        near = m_run[np.abs(depth - run.shear_depth) < 1e-6]
        lo, hi = (near[0], near[-1]) if near.size else (0.0, 0.0)
        if hi > lo:   # at a jump: the threshold's probability between the twin peaks
            return math.log(np.trapezoid(np.where((t >= lo) & (t < hi), norm.pdf(z), 0.0), dx=dz))
        x = float(np.interp(run.shear_depth, depth, m_run))
        return float(norm.logpdf(math.log(x), math.log(median), s) - math.log(x))
    dens = np.where(never, 0.0, norm.pdf(run.shear_depth, d, sd))
    return math.log(np.trapezoid(dens * norm.pdf(z), dx=dz))


def _runs() -> list[rundata.Run]:
    """Zigzag runs (jumps) and the paper's protocol (duty cycling), label sd 0.5 mm, plus copies
    with exact labels (sd 0): one at a jump, one off any."""
    zig = gelbench.generate(TRUTH, 8, 11, gelbench.BenchConfig(threshold_sd=0.12, kappa_sd=0.0, zigzag=1.0))
    paper = gelbench.generate(TRUTH, 6, 5, gelbench.BenchConfig(threshold_sd=0.12, kappa_sd=0.0))
    runs = zig + paper
    at_jump = next(r for r in runs if r.metadata["true_shear_at"] == "segment join")
    smooth = next(r for r in runs if r.metadata["true_shear_at"] == "smooth")
    exact = [dataclasses.replace(at_jump, name="exact_jump", shear_depth=at_jump.metadata["true_shear_depth"],
                                 shear_depth_sd=0.0),
             dataclasses.replace(smooth, name="exact_smooth", shear_depth=smooth.metadata["true_shear_depth"],
                                 shear_depth_sd=0.0)]
    return runs + exact


@pytest.fixture(scope="module")
def brute():
    runs = _runs()
    return runs, [ode_running_peak(r, TRUTH) for r in runs]


def test_running_peak_matches_the_ode(brute):
    runs, curves = brute
    for r, (depth, m_run) in zip(runs, curves, strict=True):
        ours = peak_curve(r.curvature(), r.length, TRUTH, ODE_STEP)
        assert ours.depth.size == depth.size and np.allclose(ours.depth, depth, atol=1e-9)
        assert np.allclose(ours.peak, m_run, rtol=1e-7, atol=1e-9)


def test_each_runs_likelihood_matches_quadrature_over_the_threshold(brute):
    runs, curves = brute
    kinds = set()
    for median, s in ((20.0, 0.12), (17.0, 0.25)):
        for r, (depth, m_run) in zip(runs, curves, strict=True):
            terms = run_terms([r], TRUTH)
            kinds.add(terms.kinds[0])
            ours = log_likelihood(math.log(median), math.log(s), terms)
            assert ours == pytest.approx(brute_log_p(r, depth, m_run, median, s), abs=5e-4), r.name
    assert kinds == {"depth", "interval", "exact", "censored"}
    assert {r.metadata["true_shear_at"] for r in runs} >= {"segment join", "smooth", None}


def test_mle_is_the_argmax_of_the_brute_force_grid(brute):
    runs, curves = brute
    runs, curves = runs[:14], curves[:14]
    median, s = fit_threshold(run_terms(runs, TRUTH))
    lm = np.linspace(math.log(median) - 0.04, math.log(median) + 0.04, 9)
    ls = np.linspace(math.log(s) - 0.2, math.log(s) + 0.2, 9)
    grid = np.array([[sum(brute_log_p(r, d, m, math.exp(a), math.exp(b), 40_001)
                          for r, (d, m) in zip(runs, curves, strict=True)) for b in ls] for a in lm])
    i, j = np.unravel_index(np.argmax(grid), grid.shape)
    assert (i, j) == (4, 4), (lm[i] - math.log(median), ls[j] - math.log(s))
    assert log_likelihood(math.log(median), math.log(s), run_terms(runs, TRUTH)) == pytest.approx(grid[4, 4],
                                                                                                  abs=0.02)


@pytest.mark.slow
@pytest.mark.parametrize(("change", "old_at_least"),
                         [({}, None), ({"F_p_rot": 60.0, "F_p_norot": 300.0, "f_c": 20.0}, 1.4)])
def test_recovers_the_threshold_on_benches_that_shear_at_jumps(change, old_at_least):
    """Zigzag benches (a third or more of the shears at a jump), 35 runs, labels off by 0.5 mm,
    true force model given: the median over eight benches of the fitted log-sd within 20 % of the
    true 0.12, of the median within 5 %. Where the tip force changes a lot between the rotation
    states (larger jumps), the exact-value fit on the same runs widens the spread by 40 % or more."""
    truth = dataclasses.replace(TRUTH, **change)
    cfg = gelbench.BenchConfig(threshold_sd=0.12, kappa_sd=0.0, zigzag=1.0)
    new, old, share = [], [], []
    for seed in range(8):
        runs = gelbench.generate(truth, 35, seed, cfg)
        at = gelbench.jump_counts(runs)
        share.append((at["segment join"] + at["rotation switch"]) / sum(at.values()))
        fitted = fit_shear_probability(runs, "double", truth).params
        new.append((fitted.f_shear, fitted.f_shear_log_sd))
        if old_at_least is not None:
            old.append(censored_mle(*thresholds(runs, truth)))
    assert np.median(share) >= 1 / 3
    m_new, s_new = np.median(new, axis=0)
    assert abs(s_new / 0.12 - 1) <= 0.2 and abs(m_new / 20.0 - 1) <= 0.05
    if old_at_least is not None:
        assert np.median(old, axis=0)[1] / 0.12 >= old_at_least


def test_bench_data_says_which_share_sheared_at_a_jump(tmp_path, capsys):
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(TRUTH.to_dict()))
    out = tmp_path / "runs"
    assert main(["bench-data", "--runs", "12", "--seed", "4", "--params", str(truth), "--zigzag", "1",
                 "--threshold-sd", "0.12", "--kappa-sd", "0", "--out", str(out), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    runs = rundata.load_runs([str(out)])
    where = [r.metadata["true_shear_at"] for r in runs]
    assert obj["sheared_at"] == {k: where.count(k) for k in ("smooth", "segment join", "rotation switch")}
    assert obj["sheared"] == sum(r.shear_depth is not None for r in runs) == sum(obj["sheared_at"].values())
    assert obj["sheared_at"]["segment join"] > 0 and obj["sheared_at"]["smooth"] > 0
    assert obj["share_sheared_at_jump"] == pytest.approx(
        (obj["sheared_at"]["segment join"] + obj["sheared_at"]["rotation switch"]) / obj["sheared"])
    assert all(r.shear_depth_sd == 0.5 for r in runs if r.shear_depth is not None)
    # a run said to shear at a join does: its true depth is a commanded join, where the model's
    # running peak jumps over its true threshold
    for r in runs:
        if r.metadata["true_shear_at"] == "segment join":
            d, t = r.metadata["true_shear_depth"], r.metadata["true_shear_threshold"]
            assert np.min(np.abs(np.cumsum(r.length) - d)) < 1e-6
            lo, hi = peak_curve(r.curvature(), r.length, TRUTH, 0.1, (d, d)).at(d)
            assert lo <= t < hi
    assert main(["bench-data", "--runs", "12", "--seed", "4", "--params", str(truth), "--zigzag", "1",
                 "--out", str(tmp_path / "text")]) == 0
    assert "at a jump of the peak f_perp" in capsys.readouterr().out


@pytest.mark.parametrize(("value", "needle"), [(-0.5, "must be >= 0"), (float("nan"), "must be finite"),
                                               ("wide", "expected a number")])
def test_bad_shear_depth_sd_exits_2_naming_file_and_field(tmp_path, capsys, value, needle):
    run = gelbench.generate(TRUTH, 1, 0, gelbench.BenchConfig(zigzag=1.0))[0].to_dict()
    run["shear_depth_sd"] = value
    folder = tmp_path / "runs"
    folder.mkdir()
    bad = folder / "gel_000.json"
    bad.write_text(json.dumps(run))
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(TRUTH.to_dict()))
    out = tmp_path / "p.json"
    assert main(["fit", str(folder), "--method", "shear-probability", "--model", "double",
                 "--params", str(truth), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and len(cap.err.strip().splitlines()) == 1
    assert str(bad) in cap.err and "shear_depth_sd" in cap.err and needle in cap.err
    assert not out.exists()
    assert main(["bench-data", "--runs", "2", "--params", str(truth), "--zigzag", "1.5",
                 "--out", str(tmp_path / "b")]) == 2
    assert "--zigzag" in capsys.readouterr().err and not (tmp_path / "b").exists()


def test_shear_depth_sd_round_trips_and_defaults_to_half_a_millimetre():
    run = gelbench.generate(TRUTH, 1, 0, gelbench.BenchConfig(zigzag=1.0, label_sd=0.25))[0]
    obj = run.to_dict()
    assert obj["shear_depth_sd"] == 0.25 and rundata.from_dict(obj, "r.json").depth_sd == 0.25
    del obj["shear_depth_sd"]
    back = rundata.from_dict(obj, "r.json")
    assert back.shear_depth_sd is None and back.depth_sd == rundata.DEFAULT_SHEAR_DEPTH_SD == 0.5
    assert "shear_depth_sd" not in back.to_dict()
