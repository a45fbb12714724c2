"""The least-squares machinery the fits share: parameters in log space, bounds, the TRF solve.

Both fits (:mod:`.force_fit`, :mod:`.shear_fit`) use ``scipy.optimize.least_squares(method="trf")``
in log space, so every parameter is strictly positive; the double model is reparameterised
as F_p,norot = F_p,rot (1 + e^t1), mu_norot = mu_rot (1 + e^t2), so F_p,rot <= F_p,norot and
mu_rot <= mu_norot hold exactly at every iterate (no clipping). Loose box bounds on the
log-parameters (F_p, f_c in [1e-6, 1e7], mu_rot in [1e-7, 50], t in [-25, 5]) only keep the
exponentials finite. Values are ordered (F_p_rot, F_p_norot, mu_rot, mu_norot, f_c).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..params import ForceParams

_LO = {"F": math.log(1e-6), "mu": math.log(1e-7), "fc": math.log(1e-6), "t": -25.0}
_HI = {"F": math.log(1e7), "mu": math.log(50.0), "fc": math.log(1e7), "t": 5.0}
_KINDS = {"single": ("F", "mu", "fc"), "double": ("F", "t", "mu", "t", "fc")}

MODELS = tuple(_KINDS)
"""The model names: ``single`` and ``double``."""


def phi1(x: np.ndarray) -> np.ndarray:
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
    """(lower, upper) of the log-parameters of ``model`` (module docstring)."""
    kinds = _KINDS[model]
    return np.array([_LO[k] for k in kinds]), np.array([_HI[k] for k in kinds])


def to_params(v: np.ndarray, model: str, kappa_max: float, f_shear: float | None) -> ForceParams:
    """The parameter set of ordered values ``v`` (module docstring)."""
    if model == "single":
        return ForceParams.single(kappa_max, float(v[0]), float(v[2]), float(v[4]), f_shear)
    return ForceParams.double(kappa_max, *map(float, v), f_shear)


def values_of(p: ForceParams) -> np.ndarray:
    """Inverse of :func:`to_params`: the ordered values of ``p``."""
    return np.array([p.F_p_rot, p.F_p_norot, p.mu_rot, p.mu_norot, p.f_c])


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


def solve(fun: Callable[[np.ndarray], np.ndarray], starts: Sequence[np.ndarray], model: str,
          **kw: Any) -> tuple[Any, int]:
    """TRF least squares of residuals ``fun(theta)`` within :func:`bounds` from every start;
    the lowest-cost ``OptimizeResult`` and the function evaluations of all starts together.
    ``kw`` goes to ``scipy.optimize.least_squares``."""
    from scipy.optimize import least_squares

    lo, hi = bounds(model)
    best, nfev = None, 0
    for th0 in starts:
        sol = least_squares(fun, np.clip(th0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf", **kw)
        nfev += sol.nfev
        if best is None or sol.cost < best.cost:
            best = sol
    return best, nfev
