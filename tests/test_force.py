"""The closed-form force model against independent computations (ODE integration, brute force)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from needle_ompl import force
from needle_ompl.params import PRESETS, ForceParams
from needle_ompl.path import NeedlePath

SHEAR_DOUBLE = PRESETS["shear-double"]
SHEAR_SINGLE = PRESETS["shear-single"]


def centreline_curvature(path: NeedlePath, h: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Curvature estimated from densely sampled 3-D points by second differences."""
    c = path.sample(h)
    s, p = c.s, c.points
    h = np.diff(s)[:, None]
    d2 = 2 * ((p[2:] - p[1:-1]) / h[1:] - (p[1:-1] - p[:-2]) / h[:-1]) / (h[1:] + h[:-1])
    kappa = np.linalg.norm(d2, axis=1)
    return s[1:-1], kappa


def ode_n(s_grid, kappa_grid, L, F_p, mu, f_c):
    """Integrate dn/ds = -mu (f_c + kappa n) from n(L) = F_p back to s = 0 (solve_ivp)."""

    def rhs(s, n):
        k = np.interp(s, s_grid, kappa_grid)
        return [-mu * (f_c + k * n[0])]

    sol = solve_ivp(rhs, (L, 0.0), [F_p], rtol=1e-10, atol=1e-10, dense_output=True, max_step=0.05)
    return sol.sol


def random_path(rng, n_seg=4, kmax=0.02):
    k = rng.uniform(0, kmax, n_seg)
    k[rng.random(n_seg) < 0.3] = 0.0
    return NeedlePath(k, rng.uniform(-np.pi, np.pi, n_seg), rng.uniform(5, 40, n_seg))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_form_matches_ode_on_3d_centreline(seed):
    rng = np.random.default_rng(seed)
    path = random_path(rng)
    p = ForceParams.single(0.02, 150.0, 0.25, 30.0)
    s_grid, k_grid = centreline_curvature(path)
    # the numerical curvature really is that of the 3-D curve
    interior = np.abs(s_grid[:, None] - path.boundaries[None, :]).min(axis=1) > 0.05
    seg = np.searchsorted(path.boundaries, s_grid, side="right") - 1
    np.testing.assert_allclose(k_grid[interior], path.curvature[seg[interior]], atol=2e-5)
    sol = ode_n(s_grid, k_grid, path.total_length, p.F_p, p.mu, p.f_c)
    prof = force.profile(path.curvature, path.length, p, spacing=1.0)
    n_ode = sol(prof.s)[0]
    np.testing.assert_allclose(prof.n, n_ode, rtol=2e-4)
    assert force.insertion_force(path.curvature, path.length, p) == pytest.approx(n_ode[0], rel=2e-4)
    inner = np.abs(prof.s[:, None] - path.boundaries[None, :]).min(axis=1) > 0.1
    k_at = np.interp(prof.s[inner], s_grid, k_grid)
    np.testing.assert_allclose(prof.f_perp[inner], k_at * n_ode[inner], rtol=2e-3, atol=1e-3)


def test_heterogeneous_tissue_matches_ode():
    rng = np.random.default_rng(5)
    path = random_path(rng, 5)
    p = ForceParams.single(0.02, 100.0, 0.2, 20.0)
    mu = rng.uniform(0.05, 0.4, 5)
    fc = rng.uniform(5, 60, 5)
    tis = force.Tissue(mu, mu, fc)
    b = path.boundaries

    def rhs(s, n):
        i = min(int(np.searchsorted(b, s, side="right") - 1), 4)
        return [-mu[i] * (fc[i] + path.curvature[i] * n[0])]

    sol = solve_ivp(rhs, (b[-1], 0.0), [p.F_p], rtol=1e-11, atol=1e-11, max_step=0.2,
                    dense_output=True)
    got = force.distal_forces(path.curvature, path.length, p.F_p, mu, fc)
    np.testing.assert_allclose(got, sol.sol(b)[0], rtol=1e-6)
    assert force.bottleneck_cost(path.curvature, path.length, p, tis) == pytest.approx(
        max(path.curvature[i] * sol.sol(b[i])[0] for i in range(5)), rel=1e-6)


def test_zero_friction_gives_kappa_times_tip_force():
    k = np.array([0.01, 0.0, 0.02, 0.005])
    p = ForceParams.single(0.02, 80.0, 0.0, 40.0)
    prof = force.profile(k, np.full(4, 20.0), p)
    np.testing.assert_allclose(prof.n, 80.0)
    np.testing.assert_allclose(prof.f_perp, k[prof.segment] * 80.0)


def test_straight_segments_are_linear():
    p = ForceParams.single(0.02, 60.0, 0.3, 25.0)
    prof = force.profile(np.zeros(2), np.array([30.0, 45.0]), p, spacing=0.5)
    np.testing.assert_allclose(prof.n, 60.0 + 0.3 * 25.0 * (75.0 - prof.s))
    assert np.all(prof.f_perp == 0.0)


def brute_force_bottleneck(kappa, length, params, n_depths=400):
    """Max over many tip depths of each shape's max f_perp, each shape by solve_ivp."""
    bounds = np.concatenate([[0.0], np.cumsum(length)])
    depths = np.unique(np.concatenate([np.linspace(1e-6, bounds[-1], n_depths), bounds[1:]]))
    best = 0.0
    for d in depths:
        k = min(int(np.searchsorted(bounds, d, side="left")) - 1, kappa.size - 1)
        k = max(k, 0)
        kap = kappa[k]
        sets = []
        if params.is_single or kap <= 0.9 * params.kappa_max:
            sets.append(params.track("rot"))
        if not params.is_single and kap >= 0.1 * params.kappa_max:
            sets.append(params.track("norot"))
        for F_p, mu in sets:
            # the shape's peak is at a segment's proximal end: integrate and read kappa n there
            ns = [F_p]
            for i in range(k, -1, -1):
                seg_len = (d - bounds[i]) if i == k else length[i]
                sol = solve_ivp(lambda s, n, i=i, mu=mu: [-mu * (params.f_c + kappa[i] * n[0])],
                                (seg_len, 0.0), [ns[-1]], rtol=1e-11, atol=1e-9)
                ns.append(sol.y[0, -1])
                best = max(best, kappa[i] * ns[-1])
    return best


@pytest.mark.parametrize("seed", range(4))
def test_two_track_rule_equals_brute_force_over_depths(seed):
    rng = np.random.default_rng(100 + seed)
    n = 5
    kappa = rng.choice([0.0, 0.004, 0.01, 0.019, 0.02], n)
    length = rng.uniform(5, 30, n)
    got = force.bottleneck_cost(kappa, length, SHEAR_DOUBLE)
    want = brute_force_bottleneck(kappa, length, SHEAR_DOUBLE, n_depths=60)
    assert got == pytest.approx(want, rel=1e-7)


def test_reference_values_and_arc_near_base_costs_more():
    k_base = np.array([0.02, 0.0, 0.0])
    k_tip = k_base[::-1].copy()
    ell = np.full(3, 50.0)
    base = force.bottleneck_cost(k_base, ell, SHEAR_DOUBLE)
    tip = force.bottleneck_cost(k_tip, ell, SHEAR_DOUBLE)
    assert base == pytest.approx(42.5, abs=0.1)
    assert tip == pytest.approx(17.8, abs=0.1)
    assert base / tip > 2.0
    for p in PRESETS.values():
        assert force.bottleneck_cost(k_base, ell, p) > force.bottleneck_cost(k_tip, ell, p)


def test_overflow_gives_inf_never_nan():
    p = ForceParams.single(0.02, 100.0, 20.0, 50.0)
    k = np.array([0.02] * 10 + [0.0])
    ell = np.full(11, 400.0)
    assert math.isinf(force.bottleneck_cost(k, ell, p))
    prof = force.profile(k, ell, p)
    assert not np.isnan(prof.n).any() and not np.isnan(prof.f_perp).any()
    assert not np.isnan(force.batch_bottleneck(k[None], ell[None], p)).any()
    state = force.INITIAL_STATE
    for kk, ll in zip(k[::-1], ell[::-1], strict=True):
        state = force.edge_update(state, kk, ll, p)
    assert math.isinf(state[2])
    assert force.proximal_force_scalar(0.0, 0.02, 1e6, 1.0, 0.0) == 0.0
    assert math.isinf(force.bottleneck_cost(np.array([0.02]), np.array([1e5]), p))


def test_batch_and_edge_updates_match_scalar_cost():
    rng = np.random.default_rng(7)
    P, S = 200, 12
    kappa = rng.uniform(0, 0.02, (P, S))
    kappa[rng.random((P, S)) < 0.3] = 0.0
    length = rng.uniform(1, 15, (P, S))
    mask = np.ones((P, S), bool)
    mask[:, 9:] = rng.random((P, 3)) < 0.5
    mask[:, 9:] = np.cumprod(mask[:, 9:], axis=1).astype(bool)
    for params in (SHEAR_DOUBLE, SHEAR_SINGLE):
        batch = force.batch_bottleneck(kappa, length, params, mask)
        for i in range(P):
            m = mask[i]
            want = force.bottleneck_cost(kappa[i, m], length[i, m], params)
            assert batch[i] == pytest.approx(want, rel=1e-12)
            state = force.INITIAL_STATE
            for kk, ll in zip(kappa[i, m][::-1], length[i, m][::-1], strict=True):
                state = force.edge_update(state, kk, ll, params)
            assert state[2] == pytest.approx(want, rel=1e-12)


def test_shear_depth_is_first_crossing_of_running_shape_cost():
    kappa = np.array([0.0, 0.02, 0.01, 0.0, 0.02])
    length = np.array([20.0, 30.0, 25.0, 20.0, 40.0])
    for params in (SHEAR_DOUBLE, SHEAR_SINGLE):
        bounds = np.concatenate([[0.0], np.cumsum(length)])
        depths = np.linspace(1e-4, bounds[-1], 4001)
        costs = []
        for d in depths:
            k, ll = force.prefix(kappa, length, d)
            costs.append(force.shape_cost(k, ll, params))
        costs = np.array(costs)
        for f_shear in (5.0, 12.0, 17.6, 25.0):
            got = force.shear_depth(kappa, length, params, f_shear)
            over = np.flatnonzero(costs > f_shear)
            if over.size == 0:
                assert got is None
            else:
                assert got == pytest.approx(depths[over[0]], abs=bounds[-1] / 4000 + 1e-6)
        assert force.shear_depth(kappa, length, params, 1e9) is None


def test_tip_force_inverts_insertion_force():
    rng = np.random.default_rng(3)
    path = random_path(rng, 6)
    for params in (SHEAR_DOUBLE, SHEAR_SINGLE):
        for track in ("rot", "norot"):
            F_p, mu = params.track(track)
            F_ins = force.distal_forces(path.curvature, path.length, F_p, mu, params.f_c)[0]
            got = force.tip_force(path.curvature, path.length, params, F_ins, track)
            assert got == pytest.approx(F_p, rel=1e-10)
    # the insertion force of a path ending in a straight (rotating) piece uses the rot set
    k, ell = np.array([0.02, 0.0]), np.array([40.0, 30.0])
    F_rot = force.distal_forces(k, ell, SHEAR_DOUBLE.F_p_rot, SHEAR_DOUBLE.mu_rot, SHEAR_DOUBLE.f_c)
    assert force.insertion_force(k, ell, SHEAR_DOUBLE) == pytest.approx(F_rot[0])


segments = st.lists(
    st.tuples(st.floats(0.0, 0.02), st.floats(0.1, 40.0), st.floats(-math.pi, math.pi)),
    min_size=1, max_size=8,
)


@settings(max_examples=80, deadline=None)
@given(segs=segments, extra=st.tuples(st.floats(0.0, 0.02), st.floats(0.1, 40.0)),
       model=st.sampled_from(list(PRESETS.values())))
def test_cost_never_drops_when_extended_at_base(segs, extra, model):
    k = np.array([s[0] for s in segs])
    ell = np.array([s[1] for s in segs])
    before = force.bottleneck_cost(k, ell, model)
    after = force.bottleneck_cost(np.r_[extra[0], k], np.r_[extra[1], ell], model)
    assert after >= before * (1 - 1e-12)


@settings(max_examples=60, deadline=None)
@given(segs=segments, c=st.floats(0.01, 100.0), model=st.sampled_from(list(PRESETS.values())))
def test_scaling_forces_scales_every_force(segs, c, model):
    k = np.array([s[0] for s in segs])
    ell = np.array([s[1] for s in segs])
    a = force.profile(k, ell, model)
    b = force.profile(k, ell, model.scaled(c))
    np.testing.assert_allclose(b.n, c * a.n, rtol=1e-9)
    np.testing.assert_allclose(b.f_perp, c * a.f_perp, rtol=1e-9, atol=1e-300)
    assert force.bottleneck_cost(k, ell, model.scaled(c)) == pytest.approx(
        c * force.bottleneck_cost(k, ell, model), rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(segs=segments, seed=st.integers(0, 2**31))
def test_cost_invariant_under_bend_angles(segs, seed):
    k = np.array([s[0] for s in segs])
    ell = np.array([s[1] for s in segs])
    phi = np.array([s[2] for s in segs])
    other = np.random.default_rng(seed).uniform(-math.pi, math.pi, phi.size)
    a = NeedlePath(k, phi, ell)
    b = NeedlePath(k, other, ell)
    # different 3-D curves, same forces: the model sees only curvature and arc length
    s_a, k_a = centreline_curvature(a, 0.05) if a.total_length < 60 else (None, None)
    if s_a is not None:
        s_b, k_b = centreline_curvature(b, 0.05)
        away = np.abs(s_a[:, None] - a.boundaries[None, :]).min(axis=1) > 0.1
        np.testing.assert_allclose(k_a[away], k_b[away], atol=1e-4)
    assert force.bottleneck_cost(a.curvature, a.length, SHEAR_DOUBLE) == \
        force.bottleneck_cost(b.curvature, b.length, SHEAR_DOUBLE)
