"""Fit the force model to insertion runs: by measured insertion force or by labelled shearing depth.

**Force fit.** Least squares on predicted minus measured insertion force over every force
sample of the fitting runs. A sample at tip depth d sees the shape ``force.prefix(kappa, l, d)``
and its insertion force is n(0) of that shape. Tip in segment j at distance u into it, with
A_j = sum_{m<j} mu kappa_m l_m and c_m = mu f_c l_m expm1(a_m)/a_m (a_m = mu kappa_m l_m):

    n(0; d) = e^{A_j + b} F_p + e^{A_j} mu f_c u phi1(b) + sum_{m<j} c_m e^{A_m},
    b = mu kappa_j u,  phi1(x) = expm1(x)/x,

i.e. affine in F_p and in f_c, evaluated for every sample of every run in one numpy pass.
For the double model the whole shaft uses the parameter set of the rotation state *at the
sample's time* (from the run's rotation-velocity series; without one, a duty-cycled segment
mixes the two sets' forces by its duty fraction, a time average).

**Shear fit.** Least squares on predicted minus labelled shearing depth, one residual per
labelled fitting run, with ``f_shear`` fixed (default 17.6 mN/mm as in the paper; ranking is
scale-invariant). The predicted depth is the first depth where the current shape's peak
f_perp exceeds f_shear, with the set(s) of the tip segment as in :func:`force.shear_depth`;
here it is solved in closed form: with n_j the force at the start of the tip segment,
segment i's force is P_ij n_j + Q_ij, so shearing needs n_j > n*_j = min_i (f_shear/kappa_i -
Q_ij)/P_ij and n_j(u) = n*_j gives u = log1p(x)/(mu kappa_j), x = (n*_j - F_p) kappa_j /
(F_p kappa_j + f_c) (u = (n*_j - F_p)/(mu f_c) on a straight tip segment).
*Never shears:* a run whose predicted shape never reaches f_shear within its commanded length
L gets the finite stand-in depth L min(f_shear / peak, 10) (peak: its bottleneck cost), the
depth at which the peak would reach f_shear if it grew in proportion to depth; it equals L
where the run just starts to shear, so the residual stays continuous there (flat beyond the
cap). *Non-smoothness:* the depth jumps where the shearing moves to a join at which the set
changes, and sticks to a join over ranges of parameters; the fit therefore uses a
finite-difference Jacobian with ``diff_step`` 1e-3 (relative, in log-parameters), screens
random starting points and runs TRF from the best few, keeping the lowest cost.

**Parameters and constraints.** Both fits use ``scipy.optimize.least_squares(method="trf")``
in log space, so every parameter is strictly positive; the double model is reparameterised
as F_p,norot = F_p,rot (1 + e^t1), mu_norot = mu_rot (1 + e^t2), so F_p,rot <= F_p,norot and
mu_rot <= mu_norot hold exactly at every iterate (no clipping). Loose box bounds on the
log-parameters (F_p, f_c in [1e-6, 1e7], mu_rot in [1e-7, 50], t in [-25, 5]) only keep the
exponentials finite. For force fits ``f_shear`` is then the mean predicted peak f_perp of
the shapes at the labelled shearing depths of the fitting runs (``force.shape_cost``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import force
from ..errors import InputError
from ..params import NONROTATING_MIN_FRACTION, ROTATING_MAX_FRACTION, ForceParams
from .rundata import Run, common_kappa_max

DEFAULT_F_SHEAR = 17.6
"""mN/mm; the paper's fixed f_shear for shear fits."""
NEVER_CAP = 10.0
"""A never-shearing run's stand-in depth is at most this many commanded lengths."""
DIFF_STEP = 1e-3
_LO = {"F": math.log(1e-6), "mu": math.log(1e-7), "fc": math.log(1e-6), "t": -25.0}
_HI = {"F": math.log(1e7), "mu": math.log(50.0), "fc": math.log(1e7), "t": 5.0}
_KINDS = {"single": ("F", "mu", "fc"), "double": ("F", "t", "mu", "t", "fc")}


def _phi1(x: np.ndarray) -> np.ndarray:
    """expm1(x)/x, 1 at x = 0."""
    safe = np.where(x > 1e-12, x, 1.0)
    return np.where(x > 1e-12, np.expm1(np.minimum(x, 700.0)) / safe, 1.0 + 0.5 * x)


def unpack(theta: np.ndarray, model: str) -> np.ndarray:
    """Log-parameters -> (F_p_rot, F_p_norot, mu_rot, mu_norot, f_c), strictly positive."""
    if model == "single":
        F, mu, fc = np.exp(theta)
        return np.array([F, F, mu, mu, fc])
    F, tF, mu, tmu, fc = theta
    return np.array([math.exp(F), math.exp(F) * (1 + math.exp(tF)), math.exp(mu),
                     math.exp(mu) * (1 + math.exp(tmu)), math.exp(fc)])


def pack(v: Sequence[float], model: str) -> np.ndarray:
    """Inverse of :func:`unpack` (ordered double values; equal ones get t at its lower bound)."""
    F, Fn, mu, mun, fc = (float(x) for x in v)
    if model == "single":
        th = np.log([F, mu, fc])
    else:
        t = [math.log(max(Fn / F - 1, 1e-11)), math.log(max(mun / mu - 1, 1e-11))]
        th = np.array([math.log(F), t[0], math.log(mu), t[1], math.log(fc)])
    lo, hi = bounds(model)
    return np.clip(th, lo + 1e-9, hi - 1e-9)


def bounds(model: str) -> tuple[np.ndarray, np.ndarray]:
    kinds = _KINDS[model]
    return np.array([_LO[k] for k in kinds]), np.array([_HI[k] for k in kinds])


def to_params(v: np.ndarray, model: str, kappa_max: float, f_shear: float | None) -> ForceParams:
    if model == "single":
        return ForceParams.single(kappa_max, float(v[0]), float(v[2]), float(v[4]), f_shear)
    return ForceParams.double(kappa_max, *map(float, v), f_shear)


def values_of(p: ForceParams) -> np.ndarray:
    return np.array([p.F_p_rot, p.F_p_norot, p.mu_rot, p.mu_norot, p.f_c])


class ForceDesign:
    """Every force sample of a set of runs, ready for the vectorised n(0) of its shape."""

    def __init__(self, runs: Sequence[Run], curvature: str = "commanded") -> None:
        k, ln, first, seg, u, w, y = [], [], [], [], [], [], []
        off = 0
        for r in runs:
            kap, lens = r.curvature(curvature), r.length
            starts = np.concatenate([[0.0], np.cumsum(lens)[:-1]])
            j = r.segment_at(r.depth)
            k.append(kap)
            ln.append(lens)
            first.append(np.full(lens.size, off))
            seg.append(j + off)
            u.append(np.clip(r.depth - starts[j], 0.0, lens[j]))
            w.append(r.norot_weight())
            y.append(r.insertion_force)
            off += lens.size

        def cat(xs: list, dt: type = float) -> np.ndarray:
            return np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)

        self.kappa, self.length, self.first = cat(k), cat(ln), cat(first, np.intp)
        self.seg, self.u, self.w, self.y = cat(seg, np.intp), cat(u), cat(w), cat(y)

    @property
    def size(self) -> int:
        return int(self.y.size)

    def unit_terms(self, mu: float) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) per sample with n(0) = A F_p + B f_c for friction ``mu``."""
        a = mu * self.kappa * self.length
        ca = np.concatenate([[0.0], np.cumsum(a)])
        A_seg = np.minimum(ca[:-1] - ca[self.first], 700.0)
        e = mu * self.length * _phi1(a) * np.exp(A_seg)
        ce = np.concatenate([[0.0], np.cumsum(e)])
        C_seg = ce[:-1] - ce[self.first]
        b = mu * self.kappa[self.seg] * self.u
        ea = np.exp(A_seg[self.seg])
        return ea * np.exp(np.minimum(b, 700.0)), ea * mu * self.u * _phi1(b) + C_seg[self.seg]

    def predict(self, v: np.ndarray) -> np.ndarray:
        """Insertion force (mN) per sample for values (F_rot, F_norot, mu_rot, mu_norot, f_c)."""
        with np.errstate(over="ignore", invalid="ignore"):
            A, B = self.unit_terms(v[2])
            out = A * v[0] + B * v[4]
            if v[1] != v[0] or v[3] != v[2]:
                A2, B2 = (A, B) if v[3] == v[2] else self.unit_terms(v[3])
                out = (1.0 - self.w) * out + self.w * (A2 * v[1] + B2 * v[4])
        return out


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
        c = mu * fc * ell * _phi1(a)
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


@dataclass(frozen=True)
class FitResult:
    """A fitted model with how the optimiser got there (``rms`` in mN or mm)."""

    params: ForceParams
    method: str
    cost: float
    rms: float
    n_residuals: int
    nfev: int
    starts: int
    success: bool
    message: str
    train_runs: tuple[str, ...]
    seconds: float
    active_bounds: tuple[str, ...] = ()
    """Parameters the optimum pressed against a box bound (not identified by these data), and
    double-model order constraints that are active (F_p,norot = F_p,rot or mu_norot = mu_rot)."""


_COORDS = {"single": ("F_p", "mu", "f_c"),
           "double": ("F_p_rot", "F_p_norot = F_p_rot", "mu_rot", "mu_norot = mu_rot", "f_c")}


def active_bounds(theta: np.ndarray, model: str, tol: float = 1e-3) -> tuple[str, ...]:
    """Names of the coordinates of ``theta`` within ``tol`` of a bound (see FitResult)."""
    lo, hi = bounds(model)
    out = []
    for name, kind, th, a, b in zip(_COORDS[model], _KINDS[model], theta, lo, hi, strict=True):
        if kind == "t":
            if th - a < tol:
                out.append(f"{name} (constraint active)")
        elif th - a < tol:
            out.append(f"{name} at its lower bound {math.exp(a):g}")
        elif b - th < tol:
            out.append(f"{name} at its upper bound {math.exp(b):g}")
    return tuple(out)


def _solve(fun, starts: list[np.ndarray], model: str, **kw):
    from scipy.optimize import least_squares

    lo, hi = bounds(model)
    best, nfev = None, 0
    for th0 in starts:
        sol = least_squares(fun, np.clip(th0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf", **kw)
        nfev += sol.nfev
        if best is None or sol.cost < best.cost:
            best = sol
    return best, nfev


def _force_start(design: ForceDesign, model: str) -> np.ndarray:
    """Best grid point in mu (per set) with F_p and f_c from non-negative linear least squares."""
    from scipy.optimize import nnls

    grid = np.geomspace(1e-4, 10.0, 13)
    terms = [design.unit_terms(m) for m in grid]
    best, best_v = math.inf, None
    for i, (A, B) in enumerate(terms):
        for j in ([i] if model == "single" else range(i, grid.size)):
            A2, B2 = terms[j]
            w = design.w
            cols = [A, B] if model == "single" else [(1 - w) * A, w * A2, (1 - w) * B + w * B2]
            x, r = nnls(np.column_stack(cols), design.y)
            if r < best:
                x = np.maximum(x, 1e-3)
                v = [x[0], x[0], grid[i], grid[i], x[1]] if model == "single" else \
                    [x[0], max(x[1], 1.001 * x[0]), grid[i], max(grid[j], 1.001 * grid[i]), x[2]]
                best, best_v = r, v
    return pack(best_v, model)


def fit_force(runs: Sequence[Run], model: str, *, kappa_max: float | None = None,
              f_shear: float | None = None, starts: int = 2, seed: int = 0,
              curvature: str = "commanded") -> FitResult:
    """Least squares on insertion force over all samples; f_shear from the labelled depths."""
    t0 = time.perf_counter()
    kmax = common_kappa_max(list(runs)) if kappa_max is None else kappa_max
    design = ForceDesign(runs, curvature)
    if design.size < 2:
        raise InputError("DATA", "force", "the fitting runs hold fewer than 2 force samples")
    th0 = _force_start(design, model)
    rng = np.random.default_rng(seed)
    inits = [th0] + [th0 + rng.normal(0.0, 0.5, th0.size) for _ in range(max(0, starts - 1))]
    sol, nfev = _solve(lambda th: design.predict(unpack(th, model)) - design.y, inits, model,
                       x_scale=1.0, max_nfev=400 * th0.size)
    v = unpack(sol.x, model)
    shear = estimate_f_shear(runs, to_params(v, model, kmax, None), curvature) if f_shear is None else f_shear
    params = to_params(v, model, kmax, shear)
    return FitResult(params, "force", float(sol.cost), math.sqrt(2 * sol.cost / design.size), design.size,
                     nfev, len(inits), bool(sol.success), str(sol.message), tuple(r.name for r in runs),
                     time.perf_counter() - t0, active_bounds(sol.x, model))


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
    sol, nfev = _solve(residual, inits, model, diff_step=DIFF_STEP, max_nfev=max_nfev, ftol=tol, xtol=tol)
    params = to_params(unpack(sol.x, model), model, kmax, f_shear)
    return FitResult(params, "shear", float(sol.cost), math.sqrt(2 * sol.cost / len(labelled)), len(labelled),
                     nfev + screen, len(inits), bool(sol.success), str(sol.message),
                     tuple(r.name for r in runs), time.perf_counter() - t0, active_bounds(sol.x, model))


def fit(runs: Sequence[Run], method: str, model: str, **kw) -> FitResult:
    """``method`` "force" or "shear", ``model`` "single" or "double"."""
    if model not in _KINDS:
        raise InputError("--model", "", f"must be 'single' or 'double', got {model!r}")
    if method == "force":
        kw.pop("f_shear", None)
        return fit_force(runs, model, **kw)
    if method == "shear":
        return fit_shear(runs, model, **kw)
    raise InputError("--method", "", f"must be 'force' or 'shear', got {method!r}")


def estimate_f_shear(runs: Sequence[Run], params: ForceParams, curvature: str = "commanded") -> float:
    """Mean over labelled runs of the peak f_perp of the shape at the labelled shearing depth."""
    peaks = [force.shape_cost(*force.prefix(r.curvature(curvature), r.length, r.shear_depth), params)
             for r in runs if r.shear_depth is not None]
    if not peaks:
        raise InputError("DATA", "shear_depth", "f_shear needs a fitting run with a labelled shearing depth")
    out = float(np.mean(peaks))
    if not (math.isfinite(out) and out > 0):
        raise InputError("DATA", "shear_depth", f"the fitted model's peak force at the labels is {out:g}")
    return out


def predict_shear_depths(runs: Sequence[Run], params: ForceParams,
                         curvature: str = "commanded") -> np.ndarray:
    """Predicted shearing depth per run (mm; +inf: never within the commanded length)."""
    if params.f_shear is None:
        raise InputError("params", "f_shear", "missing (needed to predict shearing depths)")
    design = ShearDesign(runs, params.kappa_max, params.model, curvature)
    return design.depths(values_of(params), params.f_shear)[0]


def predict_forces(run: Run, params: ForceParams, curvature: str = "commanded") -> np.ndarray:
    """Predicted insertion force (mN) at each of the run's force samples."""
    return ForceDesign([run], curvature).predict(values_of(params))


# --------------------------------------------------------------------------------------------
# Dataset-size study (the paper's fig:multifit-tau)

STUDY_SPECS = (("force", "single"), ("force", "double"), ("shear", "single"), ("shear", "double"))
_STUDY: dict = {}


@dataclass(frozen=True)
class StudyResult:
    """tau_D over all labelled runs for each spec ("force-single", ...), size and repeat."""

    sizes: tuple[int, ...]
    repeats: int
    tau: dict[str, np.ndarray]
    seconds: float
    n_runs: int

    def quartiles(self, label: str) -> np.ndarray:
        """(len(sizes), 3): lower quartile, median, upper quartile of tau_D per size."""
        return np.nanpercentile(self.tau[label], [25, 50, 75], axis=1).T


def study_subsets(n: int, sizes: Sequence[int], repeats: int, seed: int) -> list[list[np.ndarray]]:
    """The fitting runs of every (size, repeat): seeded, the same for every model."""
    return [[np.sort(np.random.default_rng([seed, d, k]).choice(n, d, replace=False)) for k in range(repeats)]
            for d in sizes]


def _study_init(runs: list[Run], fit_kw: dict) -> None:
    _STUDY.update(runs=runs, fit_kw=fit_kw,
                  labels=np.array([r.shear_depth for r in runs], float))


def _study_task(task: tuple[str, str, np.ndarray]) -> float:
    from .ranking import tau_d

    method, model, idx = task
    runs = _STUDY["runs"]
    try:
        res = fit([runs[i] for i in idx], method, model, **_STUDY["fit_kw"])
    except (InputError, ValueError):
        return math.nan
    return tau_d(_STUDY["labels"], predict_shear_depths(runs, res.params, _STUDY["fit_kw"].get(
        "curvature", "commanded")))


def dataset_size_study(runs: Sequence[Run], specs: Sequence[tuple[str, str]] = STUDY_SPECS,
                       sizes: Sequence[int] | None = None, repeats: int = 10, seed: int = 0,
                       workers: int = 2, **fit_kw) -> StudyResult:
    """For each size d, ``repeats`` fits on d random labelled runs; tau_D over all labelled runs.

    Sizes default to 1 .. n - 1. ``workers`` > 1 spreads the fits over that many processes.
    """
    from concurrent.futures import ProcessPoolExecutor

    t0 = time.perf_counter()
    labelled = [r for r in runs if r.shear_depth is not None]
    n = len(labelled)
    if n < 3:
        raise InputError("DATA", "shear_depth", f"the study needs >= 3 labelled runs, got {n}")
    sizes = tuple(range(1, n)) if sizes is None else tuple(int(d) for d in sizes)
    if not sizes or min(sizes) < 1 or max(sizes) > n:
        raise InputError("--study-sizes", "", f"sizes must lie in 1..{n}, got {sizes}")
    subsets = study_subsets(n, sizes, repeats, seed)
    tasks = [(m, k, idx) for m, k in specs for row in subsets for idx in row]
    if workers > 1:
        with ProcessPoolExecutor(workers, initializer=_study_init, initargs=(labelled, fit_kw)) as ex:
            taus = list(ex.map(_study_task, tasks, chunksize=4))
    else:
        _study_init(labelled, fit_kw)
        taus = [_study_task(t) for t in tasks]
    arr = np.array(taus).reshape(len(specs), len(sizes), repeats)
    return StudyResult(sizes, repeats, {f"{m}-{k}": arr[i] for i, (m, k) in enumerate(specs)},
                       time.perf_counter() - t0, n)
