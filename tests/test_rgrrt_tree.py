"""RG-RRT's numba nearest-reachable kernel returns what a brute-force scan with geometry.py returns."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from needle_ompl.geometry import arc_apply, arc_to_point
from needle_ompl.planners.rgrrt_tree import Tree, nearest_reachable


def brute_force(tree: Tree, q, key_max, kappa_max, depth_max, free_root=False, cone=None):
    """Shortest admissible backward arc from any node to q, node by node; with ``free_root``
    node 0 (a target with any direction, or any within ``cone`` = (axis, max angle)) reaches q
    along the straight line."""
    best = (-1, 0.0, 0.0, math.inf)
    if free_root:
        d = float(np.linalg.norm(q - tree.pos[0]))
        u = (tree.pos[0] - q) / d
        if d <= depth_max and (cone is None or math.acos(np.clip(u @ cone[0], -1, 1)) <= cone[1]):
            best = (0, 0.0, 0.0, d)
    for i in range(1 if free_root else 0, tree.n):
        if tree.key[i] > key_max:
            continue
        arc = arc_to_point(tree.pos[i], tree.rot[i], q, kappa_max, backward=True)
        if arc is not None and arc[2] < best[3] and tree.depth[i] + arc[2] <= depth_max:
            best = (i, *arc)
    return best


@pytest.mark.parametrize("free_root, cone", [(False, None), (True, None),
                                             (True, (np.array([0.6, 0.0, 0.8]), 0.5))])
@pytest.mark.slow
def test_nearest_reachable_matches_brute_force_on_random_trees(free_root, cone):
    rng = np.random.default_rng(3)
    low, high = np.array([-40.0, -40.0, -5.0]), np.array([40.0, 40.0, 135.0])
    found = 0
    for trial in range(4):
        tree = Tree(capacity=16)
        n = int(rng.integers(1, 1500))
        pos = rng.uniform(low, high, (n, 3))
        rots = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
        for i in range(n):
            tree.add(pos[i], rots[i], 0.0, 0.0, 0.0, rng.uniform(0, 10), rng.uniform(0, 150),
                     max(i - 1, 0), 0.0, 0.0, 0.0)
        for _ in range(150):
            q = rng.uniform(low - 10, high + 10)
            key_max = float(rng.uniform(2, 12))
            a = nearest_reachable(q, tree.pos, tree.rot, tree.key, tree.depth, tree.n, key_max, 0.02, 200.0,
                                  free_root, *((np.zeros(3), -2.0) if cone is None
                                               else (cone[0], math.cos(cone[1]))))
            b = brute_force(tree, q, key_max, 0.02, 200.0, free_root, cone)
            assert a[0] == b[0], (trial, q)
            if a[0] >= 0:
                found += 1
                np.testing.assert_allclose(a[1:], b[1:], rtol=1e-9)
                if free_root and a[0] == 0:
                    continue  # the straight line: its direction is the one a planted root takes
                # the arc really ends at q
                p, _ = arc_apply(tree.pos[a[0]], tree.rot[a[0]], a[1], a[2], -a[3])
                np.testing.assert_allclose(p, q, atol=1e-8)
    assert found > 100
