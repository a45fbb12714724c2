"""The frontier's single-correction bound: exact where the true factor is all the noise, and the
least admissible trial of a brute-force enumeration where it is not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needle_ompl import force
from needle_ompl.driver.planning import plan
from needle_ompl.problem import NeedleProblem
from needle_ompl.scenes.random_spheres import random_spheres_scene
from needle_ompl.simulation.correction_bound import AIM_SHARE, run_bound, trial
from needle_ompl.simulation.needle import Uncertainty

ACCURACIES = (0.2, 0.5, 1.0)


@pytest.fixture(scope="module")
def case():
    scene = random_spheres_scene(0)
    result = plan(scene, "force", "rgrrt", 0.5, 0)
    assert result.path is not None
    return NeedleProblem(scene, "force"), result.path


def test_with_the_true_factor_commanded_a_factor_alone_costs_nothing(case):
    """Commanding kappa / f to a needle of factor f executes the plan itself: its bottleneck, on
    the target, at every accuracy."""
    problem, path = case
    bottleneck = force.bottleneck_cost(path.curvature, path.length, problem.params)
    u = Uncertainty(kappa_sd=0.15, sensor_sd=0.3)
    plain = trial(problem, path, u, 3, None, math.inf)
    assert plain.outcome == "uncorrected"
    assert plain.peak == pytest.approx(bottleneck, rel=1e-6)
    assert plain.error < 1e-3
    assert run_bound(problem, path, u, 3, ACCURACIES) == pytest.approx({a: bottleneck for a in ACCURACIES},
                                                                       rel=1e-6)


def test_the_bound_is_the_least_admissible_trial_within_the_accuracy(case):
    """Against an enumeration of every depth and every aim: a trial counts at accuracy a when
    the readings knew the miss to its own accuracy a' <= a at its depth and it ends within a'."""
    problem, path = case
    u = Uncertainty(0.15, 0.1, 0.05, 0.3)
    for seed in (0, 1):
        plain = trial(problem, path, u, seed, None, math.inf)
        assert plain.miss_sd, "the readings' sd is recorded at every replan depth"
        sds = np.array(list(plain.miss_sd.values()))
        assert sds[-1] < sds[0], "the readings know the miss better as the insertion goes on"
        got = run_bound(problem, path, u, seed, ACCURACIES)
        for a in ACCURACIES:
            peaks = [plain.peak] if plain.error <= a else []
            for a2 in (x for x in ACCURACIES if x <= a):
                for d, sd in plain.miss_sd.items():
                    if sd <= a2:
                        t = trial(problem, path, u, seed, d, AIM_SHARE * a2)
                        if t.error <= a2:
                            peaks.append(t.peak)
            assert got[a] == (min(peaks) if peaks else None)
            if got[a] is not None:
                assert got[a] <= (plain.peak if plain.error <= a else math.inf)
