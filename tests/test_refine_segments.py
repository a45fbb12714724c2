"""Where refinement puts a plan's segments: splits, remeshes and each round's start, checked
against the plans' own geometry and a sampled integral of the curvature vector."""

from __future__ import annotations

import numpy as np
import pytest

from needle_ompl.force import Tissue
from needle_ompl.path import NeedlePath
from needle_ompl.planners.refine_segments import (
    MAX_ROUNDS_MORE,
    MAX_SEGMENTS,
    remeshed,
    round_start,
    split_segments,
)


def curvature_vector(path: NeedlePath, s: np.ndarray) -> np.ndarray:
    """kappa e^{i phi} of the segment holding each arc length s (parallel-transported frame)."""
    j = np.minimum(np.searchsorted(np.cumsum(path.length), s, side="right"), path.n_segments - 1)
    return path.curvature[j] * np.exp(1j * path.bend_angle[j])


def moved(a: NeedlePath, b: NeedlePath, samples: int = 200_000) -> float:
    """Integral over s of |z_a(s) - z_b(s)| (midpoint rule)."""
    L = a.total_length
    s = (np.arange(samples) + 0.5) * (L / samples)
    return float(np.abs(curvature_vector(a, s) - curvature_vector(b, s)).sum() * L / samples)


def merged(path: NeedlePath, i: int) -> NeedlePath:
    """Segments i and i+1 replaced by one of their length-weighted mean curvature vector."""
    z = path.curvature * np.exp(1j * path.bend_angle)
    ell = path.length
    zm = (z[i] * ell[i] + z[i + 1] * ell[i + 1]) / (ell[i] + ell[i + 1])
    zs = np.concatenate([z[:i], [zm], z[i + 2:]])
    ls = np.concatenate([ell[:i], [ell[i] + ell[i + 1]], ell[i + 2:]])
    return NeedlePath(np.abs(zs), np.angle(zs), ls, path.start_position, path.start_rotation)


def random_plan(seed: int, n: int) -> NeedlePath:
    rng = np.random.default_rng(seed)
    return NeedlePath(rng.uniform(0.0, 0.02, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(1.0, 20.0, n))


@pytest.mark.parametrize("seed", range(5))
def test_a_remesh_merges_the_pair_whose_merge_moves_the_curvature_least(seed):
    path = random_plan(seed, 9)
    out = remeshed(path, 1)
    assert out.n_segments == 8 and out.total_length == pytest.approx(path.total_length, rel=1e-12)
    costs = [moved(path, merged(path, i)) for i in range(path.n_segments - 1)]
    assert moved(path, out) == pytest.approx(min(costs), rel=1e-3)


def test_neighbours_of_one_arc_merge_back_into_the_same_curve():
    """A split arc among others: its halves (no jump) merge first and the curve is unchanged."""
    path = NeedlePath(np.array([0.01, 0.004, 0.015]), np.array([0.3, 1.2, -2.0]), np.array([12.0, 30.0, 8.0]))
    split = split_segments(path, 4)
    assert split.n_segments == 4
    out = remeshed(split, 1)
    np.testing.assert_allclose(out.length, path.length, rtol=1e-12)
    p, R = out.end_pose()
    q, Q = path.end_pose()
    np.testing.assert_allclose(p, q, atol=1e-9)
    np.testing.assert_allclose(R, Q, atol=1e-12)


def test_a_remesh_leaves_two_segments_at_least():
    out = remeshed(random_plan(7, 4), 10)
    assert out.n_segments == 2


def test_rounds_split_up_to_the_cap_then_start_again_once_then_end():
    path = random_plan(3, 10)
    counts = [round_start(path, level).n_segments for level in range(3)]
    assert counts == [10, 15, 23]
    assert round_start(path, 3).n_segments == MAX_SEGMENTS
    assert round_start(path, MAX_ROUNDS_MORE + 1) is None
    for level in (1, 2, 3):  # a split is the same curve
        p, R = round_start(path, level).end_pose()
        q, Q = path.end_pose()
        np.testing.assert_allclose(p, q, atol=1e-9)
        np.testing.assert_allclose(R, Q, atol=1e-12)
    capped = split_segments(path, MAX_SEGMENTS)
    assert round_start(capped, 1).n_segments == MAX_SEGMENTS  # a fresh start from the plan itself
    assert round_start(capped, 2) is None


def test_a_plan_in_heterogeneous_tissue_keeps_its_segments():
    base = random_plan(4, 5)
    n = base.n_segments
    path = NeedlePath(base.curvature, base.bend_angle, base.length,
                      tissue=Tissue(np.full(n, 0.1), np.full(n, 0.2), np.full(n, 0.5)))
    assert round_start(path, 1) is path and round_start(path, 2) is None
