"""tau_D and its permutation p-value against hand-computed cases and naive re-implementations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from needle_ompl.fitting import ranking


def naive_tau(true, pred):
    """Straight from the definition: K_D with sigma = 1 / 0.5 / 0, tau = 1 - 2 K / sum D."""
    p = [math.inf if (v is None or (isinstance(v, float) and math.isnan(v))) else v for v in pred]
    K = S = 0.0
    for i in range(len(true)):
        for j in range(i + 1, len(true)):
            D = abs(true[i] - true[j])
            S += D
            if D == 0:
                continue
            if p[i] == p[j]:
                K += 0.5 * D
            elif (true[i] < true[j]) != (p[i] < p[j]):
                K += D
    return 1 - 2 * K / S


def test_perfect_order_is_plus_one_and_reversal_minus_one():
    t = np.random.default_rng(0).uniform(20, 150, 30)
    assert ranking.tau_d(t, 3 * t + 5) == pytest.approx(1.0)
    assert ranking.tau_d(t, -t) == pytest.approx(-1.0)
    assert ranking.tau_d(t, 1000 - t) == pytest.approx(-1.0)


def test_hand_computed_example():
    # pairs: (1,2) D=1 concordant, (1,4) D=3 concordant, (2,4) D=2 discordant -> K=2, sum=6
    assert ranking.kendall_distance([1, 2, 4], [1, 3, 2]) == pytest.approx(2.0)
    assert ranking.tau_d([1, 2, 4], [1, 3, 2]) == pytest.approx(1 - 2 * 2 / 6)


def test_predicted_tie_counts_half():
    # (1,2) tied in prediction: K = 0.5 * 1; the others concordant; sum D = 6
    assert ranking.tau_d([1, 2, 4], [5, 5, 6]) == pytest.approx(1 - 2 * 0.5 / 6)


def test_never_shears_rank_last_and_tie_with_each_other():
    # pred ~ [inf, 2, inf, inf]: K = 1 (0,1) + 0.5*2 (0,2) + 0.5*3 (0,3) + 0.5*1 (2,3) = 4; sum D = 10
    got = ranking.tau_d([1, 2, 3, 4], [None, 2.0, math.inf, math.nan])
    assert got == pytest.approx(1 - 2 * 4 / 10)
    assert ranking.tau_d([1, 2, 3], [10.0, 20.0, None]) == pytest.approx(1.0)


def test_not_the_papers_printed_normalisation():
    t = [10.0, 20.0, 35.0]
    assert ranking.tau_d(t, t) == pytest.approx(1.0)   # 2 - K/sum would give 2


@pytest.mark.parametrize("seed", range(5))
def test_unit_distance_is_ordinary_kendall_tau(seed):
    rng = np.random.default_rng(seed)
    t, p = rng.normal(size=25), rng.normal(size=25)
    assert ranking.tau_d(t, p, distance="unit") == pytest.approx(stats.kendalltau(t, p).statistic)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.one_of(st.none(), st.integers(0, 4))),
                min_size=2, max_size=9))
def test_matches_naive_definition_with_ties(pairs):
    true = [float(a) for a, _ in pairs]
    pred = [None if b is None else float(b) for _, b in pairs]
    if len(set(true)) < 2:
        assert math.isnan(ranking.tau_d(true, pred))
        return
    assert ranking.tau_d(true, pred) == pytest.approx(naive_tau(true, pred), abs=1e-12)


def test_exact_p_value_matches_enumeration():
    rng = np.random.default_rng(3)
    t, p = rng.uniform(0, 100, 6), rng.uniform(0, 100, 6)
    obs = naive_tau(list(t), list(p))
    taus = [naive_tau(list(t), [p[k] for k in perm]) for perm in itertools.permutations(range(6))]
    want = np.mean(np.array(taus) >= obs - 1e-12)
    res = ranking.permutation_test(t, p)
    assert res.exact and res.n_permutations == 720
    assert res.p_value == pytest.approx(want)
    assert ranking.permutation_test(t[:5], t[:5]).p_value == pytest.approx(1 / 120)


def test_monte_carlo_p_value_is_seeded_and_bounded():
    t = np.arange(20.0)
    a = ranking.permutation_test(t, t, n_permutations=999, seed=1)
    assert not a.exact and a.p_value == pytest.approx(1 / 1000)
    rng = np.random.default_rng(0)
    p = rng.permutation(t)
    assert ranking.permutation_test(t, p, seed=5).p_value == ranking.permutation_test(t, p, seed=5).p_value


def test_p_value_is_uniform_under_random_order():
    rng = np.random.default_rng(11)
    t = rng.uniform(10, 150, 15)
    ps = [ranking.permutation_test(t, rng.permutation(t), n_permutations=199, seed=k).p_value
          for k in range(400)]
    assert stats.kstest(ps, "uniform").pvalue > 0.01
    ps = np.array(ps)
    for alpha in (0.05, 0.1, 0.5):          # valid test: P(p <= alpha) about alpha, not more
        assert np.mean(ps <= alpha) < alpha + 3 * math.sqrt(alpha * (1 - alpha) / ps.size)


def test_labelled_pairs_drops_unlabelled_runs():
    t, p = ranking.labelled_pairs([1.0, None, 3.0], [2.0, 5.0, None])
    np.testing.assert_array_equal(t, [1.0, 3.0])
    np.testing.assert_array_equal(p, [2.0, math.inf])


def test_normal_approximation_is_reported_and_small_for_strong_order():
    t = np.arange(30.0)
    res = ranking.permutation_test(t, t + np.random.default_rng(2).normal(0, 2, 30), n_permutations=2000)
    assert 0 < res.p_normal < 1e-6 and res.p_value == pytest.approx(1 / 2001)
