"""The fit by labelled shearing depth (``needle-ompl fit --method shear``).

Least squares on predicted minus labelled shearing depth, one residual per labelled fitting
run, with ``f_shear`` fixed (default 17.6 mN/mm as in the paper; ranking is scale-invariant).
The predicted depth is the first depth where the current shape's peak f_perp exceeds f_shear,
with the set(s) of the tip segment as in :func:`needle_ompl.force.shear_depth`; here it is
solved in closed form: with n_j the force at the start of the tip segment, segment i's force is
P_ij n_j + Q_ij, so shearing needs n_j > n*_j = min_i (f_shear/kappa_i - Q_ij)/P_ij and
n_j(u) = n*_j gives u = log1p(x)/(mu kappa_j), x = (n*_j - F_p) kappa_j / (F_p kappa_j + f_c)
(u = (n*_j - F_p)/(mu f_c) on a straight tip segment).

*Never shears:* a run whose predicted shape never reaches f_shear within its commanded length
L gets the finite stand-in depth L min(f_shear / peak, 10) (peak: its bottleneck cost), the
depth at which the peak would reach f_shear if it grew in proportion to depth; it equals L
where the run just starts to shear, so the residual stays continuous there (flat beyond the
cap). *Non-smoothness:* the depth jumps where the shearing moves to a join at which the set
changes, and sticks to a join over ranges of parameters; the fit therefore uses a
finite-difference Jacobian with ``diff_step`` 1e-3 (relative, in log-parameters), screens
random starting points and runs TRF from the best few, keeping the lowest cost.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..params import NONROTATING_MIN_FRACTION, ROTATING_MAX_FRACTION, ForceParams
from .least_squares import FitResult, active_bounds, phi1, solve, to_params, unpack, values_of
from .rundata import Run, common_kappa_max

DEFAULT_F_SHEAR = 17.6
"""mN/mm; the paper's fixed f_shear for shear fits."""
NEVER_CAP = 10.0
"""A never-shearing run's stand-in depth is at most this many commanded lengths."""
DIFF_STEP = 1e-3


class ShearDesign:
    """Runs padded to (R, S) segment arrays for the closed-form shearing depth of all at once."""

    def __init__(self, runs: Sequence[Run], kappa_max: float, model: str,
                 curvature: str = "commanded") -> None:
        R, S = len(runs), max(len(r.segments) for r in runs)
        self.kappa, self.length, self.mask = np.zeros((R, S)), np.zeros((R, S)), np.zeros((R, S), bool)
        for i, r in enumerate(runs):
            n = len(r.segments)
            self.kappa[i, :n], self.length[i, :n], self.mask[i, :n] = r.curvature(curvature), r.length, True
        self.start = np.cumsum(self.length, axis=1) - self.length
        self.total = self.length.sum(axis=1)
        self.labels = np.array([math.nan if r.shear_depth is None else r.shear_depth for r in runs])
        if model == "single":
            self.ok = (self.mask, self.mask)
        else:
            self.ok = (self.mask & (self.kappa <= ROTATING_MAX_FRACTION * kappa_max),
                       self.mask & (self.kappa >= NONROTATING_MIN_FRACTION * kappa_max))
        self.upper = np.triu(np.ones((S, S), bool))[None]          # [i, j]: i <= j
        self.single = model == "single"

    def _one_set(self, F: float, mu: float, fc: float, f_sh: float, ok: np.ndarray):
        k, ell = self.kappa, self.length
        a = mu * k * ell
        c = mu * fc * ell * phi1(a)
        A = np.concatenate([np.zeros((k.shape[0], 1)), np.cumsum(a, axis=1)], axis=1)[:, :-1]
        P = np.exp(np.minimum(np.where(self.upper, A[:, None, :] - A[:, :, None], 0.0), 700.0))
        W = np.where(self.upper, c[:, None, :] * P, 0.0)            # c_m e^{A_m - A_i}, m >= i
        Q = np.cumsum(W, axis=2) - W                               # sum_{i <= m < j}
        curved = self.upper & (k[:, :, None] > 0.0)
        safe_k = np.where(k > 0.0, k, 1.0)[:, :, None]
        T = np.where(curved, (f_sh / safe_k - Q) / P, np.inf)
        n_star = T.min(axis=1)                                     # (R, S) over i <= j
        delta = n_star - F
        denom = mu * (F * k + fc)
        x = np.where(np.isfinite(delta) & (delta > 0), delta * k / (F * k + fc), 0.0)
        g = np.where(x > 1e-12, np.log1p(x) / np.where(x > 1e-12, x, 1.0), 1.0 - 0.5 * x)
        u = np.where(delta <= 0, 0.0, delta / denom * g)
        hit = ok & (u <= ell)
        depth = np.where(hit, self.start + u, np.inf).min(axis=1)
        N_end = F * np.exp(np.minimum(a, 700.0)) + c
        f_end = np.where(curved, k[:, :, None] * (P * N_end[:, None, :] + Q), 0.0).max(axis=1)
        peak = np.where(ok, f_end, 0.0).max(axis=1)
        return depth, peak

    def depths(self, v: np.ndarray, f_sh: float) -> tuple[np.ndarray, np.ndarray]:
        """(predicted depth, inf when never; peak shape cost over the whole insertion) per run."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            d, pk = self._one_set(v[0], v[2], v[4], f_sh, self.ok[0])
            if not self.single:
                d2, pk2 = self._one_set(v[1], v[3], v[4], f_sh, self.ok[1])
                d, pk = np.minimum(d, d2), np.maximum(pk, pk2)
        return d, pk

    def stand_in(self, v: np.ndarray, f_sh: float) -> np.ndarray:
        """Predicted depths with never-shears replaced by L min(f_shear / peak, NEVER_CAP)."""
        d, pk = self.depths(v, f_sh)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.minimum(np.where(pk > 0, f_sh / pk, NEVER_CAP), NEVER_CAP)
        return np.where(np.isfinite(d), d, self.total * ratio)


def _shear_screen(model: str, kmax: float, f_sh: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Random log-parameters around the scales at which shearing happens within ~3-300 mm."""
    F = math.log(f_sh / kmax) + rng.uniform(math.log(0.02), 0.0, n)
    mu = rng.uniform(math.log(0.01), math.log(2.0), n)
    fc = math.log(f_sh / kmax) + rng.uniform(math.log(1 / 300), math.log(1 / 3), n) - mu
    if model == "single":
        return np.column_stack([F, mu, fc])
    return np.column_stack([F, rng.uniform(-4, 1.5, n), mu, rng.uniform(-4, 1, n), fc])


def fit_shear(runs: Sequence[Run], model: str, *, kappa_max: float | None = None,
              f_shear: float = DEFAULT_F_SHEAR, starts: int = 3, screen: int = 64, seed: int = 0,
              curvature: str = "commanded", max_nfev: int = 300, tol: float = 1e-6) -> FitResult:
    """Least squares on shearing depth (labelled runs only) with f_shear fixed."""
    t0 = time.perf_counter()
    kmax = common_kappa_max(list(runs)) if kappa_max is None else kappa_max
    labelled = [r for r in runs if r.shear_depth is not None]
    if not labelled:
        raise InputError("DATA", "shear_depth", "no fitting run has a labelled shearing depth")
    design = ShearDesign(labelled, kmax, model, curvature)

    def residual(th: np.ndarray) -> np.ndarray:
        return np.nan_to_num(design.stand_in(unpack(th, model), f_shear) - design.labels,
                             nan=1e6, posinf=1e6, neginf=-1e6)

    rng = np.random.default_rng(seed)
    cands = _shear_screen(model, kmax, f_shear, screen, rng)
    costs = np.array([np.sum(residual(c) ** 2) for c in cands])
    inits = [cands[i] for i in np.argsort(costs)[:max(1, starts)]]
    sol, nfev = solve(residual, inits, model, diff_step=DIFF_STEP, max_nfev=max_nfev, ftol=tol, xtol=tol)
    params = to_params(unpack(sol.x, model), model, kmax, f_shear)
    return FitResult(params, "shear", float(sol.cost), math.sqrt(2 * sol.cost / len(labelled)), len(labelled),
                     nfev + screen, len(inits), bool(sol.success), str(sol.message),
                     tuple(r.name for r in runs), time.perf_counter() - t0, active_bounds(sol.x, model))


def predict_shear_depths(runs: Sequence[Run], params: ForceParams,
                         curvature: str = "commanded") -> np.ndarray:
    """Predicted shearing depth per run (mm; +inf: never within the commanded length)."""
    if params.f_shear is None:
        raise InputError("params", "f_shear", "missing (needed to predict shearing depths)")
    design = ShearDesign(runs, params.kappa_max, params.model, curvature)
    return design.depths(values_of(params), params.f_shear)[0]
