"""Fits on synthetic runs from known parameters; predictors against needle_ompl.force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needle_ompl import force
from needle_ompl.fitting import dataset_study, force_fit, gelbench, least_squares, methods, ranking, shear_fit
from needle_ompl.fitting.rundata import Run, Segment
from needle_ompl.params import ForceParams

TRUTH = ForceParams.double(0.02, 80.0, 170.0, 0.20, 0.25, 48.0, 12.0)
LOW_NOISE = gelbench.BenchConfig(kappa_sd=0.0, force_noise=0.5, threshold_sd=0.01, label_sd=0.1)


@pytest.fixture(scope="module")
def low_noise_runs():
    return gelbench.generate(TRUTH, 35, 7, LOW_NOISE)


def random_run(rng, kmax=0.02):
    segs = []
    for _ in range(int(rng.integers(1, 6))):
        kind = str(rng.choice(["rotating", "non-rotating", "duty-cycled"]))
        d = {"rotating": 0.0, "non-rotating": 1.0}.get(kind, float(rng.uniform(0.05, 0.95)))
        segs.append(Segment(float(rng.uniform(5, 50)), d * kmax, kind, d))
    L = sum(s.length for s in segs)
    depth = np.sort(np.concatenate([[0.0, L], rng.uniform(0, L, 20)]))
    return Run("r", kmax, 5.0, tuple(segs), depth, depth / 5, np.zeros(depth.size))


def random_params(rng):
    F, mu = rng.uniform(10, 200), rng.uniform(0.01, 1.0)
    if rng.random() < 0.3:
        return ForceParams.single(0.02, F, mu, rng.uniform(1, 60), rng.uniform(2, 40))
    return ForceParams.double(0.02, F, F * rng.uniform(1, 3), mu, mu * rng.uniform(1, 3),
                              rng.uniform(1, 60), rng.uniform(2, 40))


@pytest.mark.parametrize("seed", range(4))
def test_vectorised_insertion_force_matches_distal_forces(seed):
    rng = np.random.default_rng(seed)
    for _ in range(10):
        run, p = random_run(rng), random_params(rng)
        design = force_fit.ForceDesign([run, run])
        for track in ("rot", "norot"):
            F, mu = p.track(track)
            A, B = design.unit_terms(mu)
            want = [force.distal_forces(*force.prefix(run.curvature(), run.length, d), F, mu, p.f_c)[0]
                    for d in run.depth]
            np.testing.assert_allclose((A * F + B * p.f_c)[: run.n_samples], want, rtol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_closed_form_shear_depth_matches_root_finding(seed):
    rng = np.random.default_rng(100 + seed)
    runs = [random_run(rng) for _ in range(25)]
    for p in (random_params(rng) for _ in range(4)):
        got = shear_fit.predict_shear_depths(runs, p)
        _, peak = shear_fit.ShearDesign(runs, 0.02, p.model).depths(least_squares.values_of(p), p.f_shear)
        for run, g, pk in zip(runs, got, peak, strict=True):
            want = force.shear_depth(run.curvature(), run.length, p, p.f_shear)
            assert (math.isinf(g) if want is None else g == pytest.approx(want, abs=1e-7))
            assert pk == pytest.approx(force.bottleneck_cost(run.curvature(), run.length, p), rel=1e-10)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-30, 10), min_size=5, max_size=5))
def test_reparameterisation_keeps_the_constraints(theta):
    v = least_squares.unpack(np.array(theta), "double")
    assert np.all(v > 0) and v[0] <= v[1] and v[2] <= v[3]


def test_bench_is_seeded_synthetic_and_jumps_when_rotation_stops():
    cfg = gelbench.BenchConfig(force_noise=0.0)
    a, b = gelbench.generate(TRUTH, 3, 5, cfg), gelbench.generate(TRUTH, 3, 5, cfg)
    np.testing.assert_array_equal(a[2].insertion_force, b[2].insertion_force)
    assert all(r.synthetic and "SYNTHETIC" in r.metadata["note"] for r in a)
    for r in a:
        rot = r.rotating_at(r.time)
        stops = np.flatnonzero(rot[:-1] & ~rot[1:])
        assert stops.size
        assert np.all(np.diff(r.insertion_force)[stops] > 0.5 * (TRUTH.F_p_norot - TRUTH.F_p_rot))


def test_bench_shearing_agrees_with_force_shear_depth_without_duty_cycling():
    cfg = gelbench.BenchConfig(threshold_sd=0.0, label_sd=0.0, duty_probability=0.0, kappa_sd=0.002)
    for r in gelbench.generate(TRUTH, 8, 2, cfg):
        k_true = r.metadata["true_kappa_max"]
        kappa = np.array([s.duty_fraction for s in r.segments]) * k_true
        want = force.shear_depth(kappa, r.length, TRUTH, TRUTH.f_shear)
        assert (r.shear_depth is None) if want is None else r.shear_depth == pytest.approx(want, abs=1e-6)


def _tau(runs, params):
    pred = shear_fit.predict_shear_depths(runs, params)
    return ranking.tau_d(*ranking.labelled_pairs([r.shear_depth for r in runs], pred))


def test_force_fit_recovers_double_parameters(low_noise_runs):
    res = methods.fit(low_noise_runs[:12], "force", "double")
    got = res.params
    for name in ("F_p_rot", "F_p_norot", "mu_rot", "mu_norot", "f_c"):
        assert getattr(got, name) == pytest.approx(getattr(TRUTH, name), rel=0.05), name
    assert got.f_shear == pytest.approx(TRUTH.f_shear, rel=0.05)
    assert got.F_p_rot <= got.F_p_norot and got.mu_rot <= got.mu_norot
    assert _tau(low_noise_runs, got) >= 0.9


def test_force_fit_recovers_single_parameters():
    truth = ForceParams.single(0.02, 120.0, 0.3, 30.0, 12.0)
    runs = gelbench.generate(truth, 12, 3, LOW_NOISE)
    got = methods.fit(runs, "force", "single").params
    for name in ("F_p", "mu", "f_c", "f_shear"):
        assert getattr(got, name) == pytest.approx(getattr(truth, name), rel=0.05), name


def test_f_shear_of_a_force_fit_is_the_mean_peak_at_the_labels(low_noise_runs):
    got = methods.fit(low_noise_runs[:6], "force", "single").params
    peaks = [force.shape_cost(*force.prefix(r.curvature(), r.length, r.shear_depth), got)
             for r in low_noise_runs[:6] if r.shear_depth is not None]
    assert got.f_shear == pytest.approx(np.mean(peaks))


@pytest.mark.parametrize("model", ["single", "double"])
def test_shear_fit_ranks_well(low_noise_runs, model):
    res = methods.fit(low_noise_runs[:12], "shear", model)
    assert res.params.f_shear == shear_fit.DEFAULT_F_SHEAR
    assert _tau(low_noise_runs, res.params) >= 0.9


def test_constraints_hold_when_the_data_would_break_them():
    wrong = ForceParams.double(0.02, 170.0, 80.0, 0.30, 0.15, 48.0, 12.0)   # rot > norot
    runs = gelbench.generate(wrong, 10, 9, LOW_NOISE)
    for method in ("force", "shear"):
        p = methods.fit(runs, method, "double").params
        assert min(p.F_p_rot, p.mu_rot, p.f_c) > 0
        assert p.F_p_rot <= p.F_p_norot and p.mu_rot <= p.mu_norot


def test_never_shearing_stand_in_is_finite_and_continuous():
    run = random_run(np.random.default_rng(1))
    design = shear_fit.ShearDesign([run], 0.02, "single")
    v = least_squares.values_of(ForceParams.single(0.02, 50.0, 0.2, 20.0))
    peak = design.depths(v, 1.0)[1][0]
    below, above = design.stand_in(v, peak * 1.0001)[0], design.stand_in(v, peak * 0.9999)[0]
    assert math.isfinite(below) and below == pytest.approx(run.total_length, rel=1e-3)
    assert above == pytest.approx(run.total_length, rel=2e-2)


def test_dataset_size_study_shapes(low_noise_runs):
    res = dataset_study.dataset_size_study(low_noise_runs[:8], [("force", "single"), ("shear", "single")],
                                     sizes=[1, 3], repeats=2, workers=1)
    assert res.sizes == (1, 3) and set(res.tau) == {"force-single", "shear-single"}
    assert res.tau["force-single"].shape == (2, 2) and np.all(np.isfinite(res.tau["shear-single"]))
    assert dataset_study.study_subsets(8, [3], 2, 0)[0][1].size == 3


def test_active_bounds_are_reported():
    lo, hi = least_squares.bounds("double")
    theta = np.array([lo[0], lo[1], 0.0, 1.0, hi[4]])
    notes = least_squares.active_bounds(theta, "double")
    assert any("F_p_rot at its lower bound" in n for n in notes)
    assert any("F_p_norot = F_p_rot" in n for n in notes)
    assert any("f_c at its upper bound" in n for n in notes)
    assert least_squares.active_bounds(np.zeros(3), "single") == ()
