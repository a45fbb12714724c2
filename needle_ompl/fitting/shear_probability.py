"""The shear threshold as a distribution (``needle-ompl fit --method shear-probability``).

The tissue shears where the peak f_perp of the current needle shape first passes a threshold
F_shear that differs from run to run. Model: ln F_shear ~ N(ln m, s^2), a log-normal of median
m and log-sd s, so P(damage | peak f_perp F) = Phi((ln F - ln m) / s) (:func:`p_damage`).

Data, under a force model: a run sheared where the running peak f_perp M(x) (the largest over
every shape up to tip depth x, :mod:`.peak_curve`) first passed its threshold, and its label
is that depth plus a normal error of sd ``shear_depth_sd``. Where M rises smoothly the depth
pins the threshold; where it jumps (the tip enters a segment of the other rotation state and
its F_p changes along the whole shaft) the depth only says that the threshold lies between the
peaks just before and just after. The likelihood (:mod:`.depth_likelihood`) counts both, and
marginalises the label's error over a depth grid; a run that never sheared is right-censored
(threshold above its whole insertion's bottleneck). Maximum likelihood (:func:`fit_threshold`)
over (ln m, ln s) by L-BFGS-B, from the exact-value fit (:func:`censored_mle`) on M at the
labels::

    log L_exact(m, s) = sum_sheared [ln phi(z_i) - ln s - ln x_i] + sum_censored ln(1 - Phi(z_j)),
    z = (ln x - ln m) / s,

which takes x_i as the threshold itself. :func:`thresholds` gives the x_i of the fit before
interval censoring, the peak of the shape with the tip at the label (kept as the reference that
``scripts/bench_shear_fit.py`` measures against; it widens the spread where runs shear at
jumps). The force model comes from a parameter file (e.g. a force fit, whose scale is in mN)
or, without one, from the shear fit on the same runs
(:func:`needle_ompl.fitting.shear_fit.fit_shear`). Labelled depths fix the model's shape but
not its scale (every force times c gives the same depths with the threshold times c), so a
shear-only fit states m in the units its fixed ``f_shear`` sets; s is scale-free.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize
from scipy.special import log_ndtr, ndtr

from .. import force
from ..errors import InputError
from ..params import ForceParams
from .depth_likelihood import Terms, log_density, run_terms
from .depth_likelihood import log_likelihood as depth_log_likelihood
from .least_squares import FitResult
from .rundata import Run

GRID = 0.5
"""mm between the shapes whose largest peak bounds a never-shearing run's threshold in the
exact-value fit (:func:`thresholds`)."""
MIN_LOG_SD = 1e-4
"""Smallest log-sd the likelihood is searched over (a degenerate sample has s -> 0)."""
NOT_IDENTIFIED = "no run sheared: the threshold's distribution is not identified"


def p_damage(peak: float | np.ndarray, median: float, log_sd: float) -> float | np.ndarray:
    """P(F_shear <= peak) for ln F_shear ~ N(ln median, log_sd^2)."""
    peak = np.asarray(peak, float)
    with np.errstate(divide="ignore"):
        z = (np.log(peak) - math.log(median)) / log_sd
    out = ndtr(z)
    return float(out) if out.ndim == 0 else out


def peak_at(kappa: np.ndarray, length: np.ndarray, params: ForceParams, depth: float) -> float:
    """Peak f_perp of the shape whose tip is at ``depth``."""
    k, ell = force.prefix(kappa, length, depth)
    return force.shape_cost(k, ell, params)


def largest_peak(kappa: np.ndarray, length: np.ndarray, params: ForceParams) -> float:
    """The largest peak f_perp over the insertion's shapes (module docstring)."""
    total = float(np.sum(length))
    ends = np.cumsum(length)
    depths = np.unique(np.concatenate([np.arange(GRID, total, GRID), ends, ends - 1e-9, [total]]))
    return max(peak_at(kappa, length, params, float(d)) for d in depths if d > 0.0)


def thresholds(runs: Sequence[Run], params: ForceParams, curvature: str = "commanded"
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per run the threshold observation (mN/mm) and whether it is censored (never sheared)."""
    x, censored = np.empty(len(runs)), np.zeros(len(runs), bool)
    for i, r in enumerate(runs):
        k, ell = r.curvature(curvature), r.length
        if r.shear_depth is None:
            x[i], censored[i] = largest_peak(k, ell, params), True
        else:
            x[i] = peak_at(k, ell, params, float(r.shear_depth))
    return x, censored


def log_likelihood(log_median: float, log_sd: float, x: np.ndarray, censored: np.ndarray) -> float:
    """log L of the censored log-normal sample (module docstring) at (ln m, ln s)."""
    z = (np.log(x[censored]) - log_median) / math.exp(log_sd)
    return float(np.sum(log_density(x[~censored], log_median, log_sd)) + np.sum(log_ndtr(-z)))


def censored_mle(x: np.ndarray, censored: np.ndarray) -> tuple[float, float]:
    """(median, log-sd) maximising :func:`log_likelihood`; InputError when the runs cannot
    tell (no run sheared, or every positive peak missing)."""
    x = np.asarray(x, float)
    censored = np.asarray(censored, bool)
    if not np.all(np.isfinite(x)) or np.any(x <= 0.0):
        raise InputError("runs", "shear_depth", "a run's peak f_perp at its shearing depth is not positive")
    seen = np.log(x[~censored])
    if seen.size == 0:
        raise InputError("runs", "shear_depth", NOT_IDENTIFIED)
    sd0 = float(seen.std()) if seen.size > 1 and seen.std() > 0 else 0.1
    start = np.array([float(seen.mean()), math.log(sd0)])
    return _maximise(lambda t: log_likelihood(t[0], t[1], x, censored), start)


def _maximise(log_l: Callable[[np.ndarray], float], start: np.ndarray) -> tuple[float, float]:
    """(median, log-sd) at the maximum of ``log_l`` over (ln m, ln s) by L-BFGS-B from ``start``,
    ln s within [ln MIN_LOG_SD, ln 10]."""
    res = minimize(lambda t: -log_l(t), start, method="L-BFGS-B",
                   bounds=[(None, None), (math.log(MIN_LOG_SD), math.log(10.0))])
    return math.exp(float(res.x[0])), math.exp(float(res.x[1]))


def _start(terms: Terms) -> np.ndarray:
    """(ln m, ln s) to start from: the exact-value fit (:func:`censored_mle`) on M at each
    label (the positive ones) and the censored runs' bottlenecks."""
    x = terms.at_label[terms.at_label > 0.0]
    if x.size == 0:
        return np.array([0.0, math.log(0.1)])
    tops = terms.lo[np.isinf(terms.hi)]
    tops = np.where(tops > 0.0, tops, float(x.min()))
    m, sd = censored_mle(np.concatenate([x, tops]),
                         np.concatenate([np.zeros(x.size, bool), np.ones(tops.size, bool)]))
    return np.array([math.log(m), math.log(max(sd, 10.0 * MIN_LOG_SD))])


def fit_threshold(terms: Terms) -> tuple[float, float]:
    """(median, log-sd) maximising :func:`.depth_likelihood.log_likelihood`; InputError when no
    run sheared (the threshold's distribution is not identified)."""
    if all(k == "censored" for k in terms.kinds):
        raise InputError("runs", "shear_depth", NOT_IDENTIFIED)
    return _maximise(lambda t: depth_log_likelihood(t[0], t[1], terms), _start(terms))


def fit_shear_probability(runs: Sequence[Run], model: str, params: ForceParams | None = None,
                          curvature: str = "commanded", **shear_kw) -> FitResult:
    """The threshold distribution of ``runs`` under ``params`` (or the shear fit of ``runs``
    with ``model``); the result's parameters carry ``f_shear`` = median and ``f_shear_log_sd``."""
    t0 = time.perf_counter()
    if params is None:
        from .shear_fit import fit_shear

        params = fit_shear(runs, model, curvature=curvature, **shear_kw).params
    elif params.model != model:
        raise InputError("--params", "model", f"is {params.model!r}, but --model is {model!r}")
    terms = run_terms(runs, params, curvature)
    median, log_sd = fit_threshold(terms)
    nll = -depth_log_likelihood(math.log(median), math.log(log_sd), terms)
    fitted = replace(params, f_shear=median, f_shear_log_sd=log_sd)
    c = {k: terms.count(k) for k in ("depth", "interval", "exact", "censored")}
    return FitResult(fitted, "shear-probability", nll, float("nan"), len(runs), 0, 1, True,
                     f"{len(runs) - c['censored']} sheared ({c['depth']} with a label sd, "
                     f"{c['interval']} exactly at a jump, {c['exact']} exact), {c['censored']} censored",
                     tuple(r.name for r in runs), time.perf_counter() - t0)
