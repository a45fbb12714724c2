"""The tip filter against a brute-force posterior, and its predicted miss against sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needle_ompl import force
from needle_ompl.geometry import frame_from_direction
from needle_ompl.simulation.estimator import TipFilter
from needle_ompl.simulation.needle import Uncertainty
from needle_ompl.simulation.sensing import BASELINE, read_sensor, trace

KAPPA, PHI, STEP, STEPS = 0.01, 0.7, 0.5, 80
"""A constant arc (1/mm, rad, mm, steps): 40 mm bending the tip by 0.4 rad."""


def _readings(factor: float, sd: float, seed: int):
    """The true chain of STEPS steps with curvature factor ``factor`` and its noisy readings."""
    p0, R0 = np.zeros(3), frame_from_direction(np.array([0.0, 0.0, 1.0]))
    k = np.full(STEPS, KAPPA)
    phi, ell = np.full(STEPS, PHI), np.full(STEPS, STEP)
    rng = np.random.default_rng(seed)
    truth, readings = [], []
    p, R = p0, R0
    for j in range(STEPS):
        p, R = trace(k[j:j + 1], phi[j:j + 1], ell[j:j + 1], factor, p, R)
        p = p[0]
        truth.append((p, R))
        readings.append(read_sensor(p, R, sd, rng.standard_normal(5)))
    return p0, R0, truth, readings


def _posterior(p0, R0, readings, sd: float, prior_sd: float):
    """The exact posterior of the factor on a grid: prior N(1, prior_sd^2) times the readings'
    likelihood (positions N(chain, sd^2), tangent tilts N(0, (sd / BASELINE)^2) across the
    chain's frame), with its mean and sd, and the posterior mean of the last tip position."""
    grid = np.linspace(0.6, 1.4, 4001)
    logp = np.empty(grid.size)
    tips = np.empty((grid.size, 3))
    y = np.array([r[0] for r in readings])
    t = np.array([r[1] for r in readings])
    k, phi, ell = np.full(STEPS, KAPPA), np.full(STEPS, PHI), np.full(STEPS, STEP)
    for i, f in enumerate(grid):
        chain = np.empty((STEPS, 3))
        frames = []
        p, R = p0, R0
        for j in range(STEPS):
            q, R = trace(k[j:j + 1], phi[j:j + 1], ell[j:j + 1], f, p, R)
            p = q[0]
            chain[j] = p
            frames.append(R)
        tilt = np.array([[t[j] @ frames[j][:, 0], t[j] @ frames[j][:, 1]] for j in range(STEPS)])
        logp[i] = (-0.5 * ((f - 1.0) / prior_sd) ** 2 - 0.5 * np.sum((y - chain) ** 2) / sd**2
                   - 0.5 * np.sum(tilt**2) / (sd / BASELINE) ** 2)
        tips[i] = chain[-1]
    w = np.exp(logp - logp.max())
    w /= w.sum()
    mean = float(w @ grid)
    return mean, math.sqrt(float(w @ (grid - mean) ** 2)), w @ tips


@pytest.mark.parametrize("factor, seed", [(1.0, 0), (1.2, 1), (0.85, 2)])
def test_filter_factor_matches_the_exact_posterior(factor, seed):
    sd, prior_sd = 0.3, 0.15
    p0, R0, truth, readings = _readings(factor, sd, seed)
    kf = TipFilter(p0, R0, Uncertainty(prior_sd, 0.0, 0.0, sd))
    for (p, t) in readings:
        kf.observe(KAPPA, PHI, STEP, p, t)
    mean, post_sd, tip = _posterior(p0, R0, readings, sd, prior_sd)
    assert abs(kf.factor - mean) <= 0.1 * post_sd
    assert kf.factor_sd == pytest.approx(post_sd, rel=0.1)
    # the tip position: the chain at the posterior factor, within a small share of the sensor noise
    assert np.linalg.norm(kf.p - tip) <= 0.03 * sd
    # and the truth within the filter's own uncertainty
    assert abs(kf.factor - factor) <= 4.0 * kf.factor_sd


def test_predicted_miss_covariance_matches_sampling():
    """The miss of a straight rest of 20 mm from the estimate: its covariance from the filter's
    against the spread of the end over draws of the error state from the filter's covariance."""
    sd = 0.3
    p0, R0, _, readings = _readings(1.1, sd, 3)
    kf = TipFilter(p0, R0, Uncertainty(0.15, 0.05, 0.05, sd))
    for (p, t) in readings:
        kf.observe(KAPPA, PHI, STEP, p, t)
    b = np.array([[KAPPA * kf.factor * math.cos(PHI), KAPPA * kf.factor * math.sin(PHI)]] * 2)
    ell = np.array([10.0, 10.0])
    target = kf.p + 20.0 * kf.R[:, 2]
    m, S, (_, Re) = kf.miss(b, ell, 2, target)
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal(np.zeros(8), kf.P, 4000)
    from needle_ompl.simulation.correction import chain_end
    from needle_ompl.simulation.estimator import rotation

    ends = []
    for x in draws:
        R = rotation(x[3:6]) @ kf.R
        c, s = math.cos(kf.phi_offset + x[7]), math.sin(kf.phi_offset + x[7])
        bb = b * (kf.factor + x[6]) / kf.factor @ np.array([[c, s], [-s, c]])
        ends.append(Re[:, :2].T @ (chain_end(kf.p + x[:3], R, bb, ell)[0] - target))
    ends = np.array(ends)
    np.testing.assert_allclose(ends.mean(axis=0), m, atol=0.1 * math.sqrt(np.trace(S)))
    np.testing.assert_allclose(np.cov(ends.T), S, rtol=0.15, atol=0.02 * np.trace(S))


def test_sensor_noise_alone_brings_no_corrections():
    """A needle that executes its plan exactly, read with 0.3 mm noise: the filter loop finds
    no miss it is sure of and corrects (almost) never; the window fit corrects at every replan,
    chasing its own estimate's noise. Both end near the target."""
    from needle_ompl.driver.planning import plan
    from needle_ompl.problem import NeedleProblem
    from needle_ompl.scenes.random_spheres import random_spheres_scene
    from needle_ompl.simulation.controller import Loop
    from needle_ompl.simulation.outcome import outcome
    from needle_ompl.simulation.run import simulate

    scene = random_spheres_scene(0)
    path = plan(scene, "force", "rgrrt", 0.5, 0).path
    problem = NeedleProblem(scene, "force")
    u = Uncertainty(0.0, 0.0, 0.0, 0.3)
    bottleneck = force.bottleneck_cost(path.curvature, path.length, scene.force_model)
    counts = {}
    for estimator in ("filter", "window"):
        n = replans = 0
        for seed in range(4):
            ex = simulate(problem, path, u, Loop(10.0, local=True, estimator=estimator), seed)
            n += sum(r.outcome != "on plan" for r in ex.replans)
            replans += len(ex.replans)
            measured = outcome(problem, ex.path, shear=False)[1]
            assert measured["target_error"] <= 1.0
            if estimator == "filter":  # the plan executed as planned: its own bottleneck
                assert measured["peak_force"] <= 1.01 * bottleneck
        counts[estimator] = (n, replans)
    assert counts["filter"][0] <= 0.1 * counts["filter"][1]
    assert counts["window"][0] >= 0.8 * counts["window"][1]
