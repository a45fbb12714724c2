"""Benchmark: batched force evaluation vs a plain per-segment Python loop; the O(1) edge update.

    .venv/bin/python scripts/bench_force.py [--paths 10000] [--segments 12] [--repeat 5]

Prints segment evaluations per second (median of repeats) for both, their ratio, and the
single-edge update time in microseconds.
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit

import numpy as np

from needle_ompl import force
from needle_ompl.params import PRESETS


def python_loop(kappa, length, params):
    """The baseline: the scalar closed form, one segment at a time, in plain Python."""
    out = []
    for k_row, l_row in zip(kappa.tolist(), length.tolist(), strict=True):
        state = force.INITIAL_STATE
        for k, ell in zip(reversed(k_row), reversed(l_row), strict=True):
            state = force.edge_update(state, k, ell, params)
        out.append(state[2])
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=10_000)
    ap.add_argument("--segments", type=int, default=12)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    P, S = args.paths, args.segments
    kappa = rng.uniform(0, 0.02, (P, S))
    kappa[rng.random((P, S)) < 0.3] = 0.0
    length = rng.uniform(1, 15, (P, S))
    segs = P * S
    for name in ("shear-double", "shear-single"):
        params = PRESETS[name]
        batch_t, loop_t = [], []
        for _ in range(args.repeat):
            t = time.perf_counter()
            a = force.batch_bottleneck(kappa, length, params)
            batch_t.append(time.perf_counter() - t)
            t = time.perf_counter()
            b = python_loop(kappa, length, params)
            loop_t.append(time.perf_counter() - t)
        assert np.allclose(a, b, rtol=1e-12)
        mb, ml = statistics.median(batch_t), statistics.median(loop_t)
        print(f"{name:13s} batched {segs / mb / 1e6:8.2f} M segments/s | python loop "
              f"{segs / ml / 1e6:6.3f} M segments/s | ratio {ml / mb:6.1f}x")
        state = (120.0, 200.0, 3.0)
        n = 200_000
        per = min(timeit.repeat(lambda st=state, pr=params: force.edge_update(st, 0.013, 4.0, pr),
                                number=n, repeat=5)) / n
        step_args = (120.0, 200.0, 3.0, 0.013, 4.0, params.kappa_max, params.F_p_rot,
                     params.F_p_norot, params.mu_rot, params.mu_norot, params.f_c, params.is_single)
        per_raw = min(timeit.repeat(lambda a=step_args: force.edge_step(*a), number=n, repeat=5)) / n
        print(f"{'':13s} single-edge update: edge_update {per * 1e6:.2f} us, "
              f"edge_step {per_raw * 1e6:.2f} us (one Python call)")


if __name__ == "__main__":
    main()
