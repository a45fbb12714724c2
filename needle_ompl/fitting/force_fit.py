"""The fit by measured insertion force (``needle-ompl fit --method force``).

Least squares on predicted minus measured insertion force over every force sample of the
fitting runs. A sample at tip depth d sees the shape ``force.prefix(kappa, l, d)`` and its
insertion force is n(0) of that shape. Tip in segment j at distance u into it, with
A_j = sum_{m<j} mu kappa_m l_m and c_m = mu f_c l_m expm1(a_m)/a_m (a_m = mu kappa_m l_m):

    n(0; d) = e^{A_j + b} F_p + e^{A_j} mu f_c u phi1(b) + sum_{m<j} c_m e^{A_m},
    b = mu kappa_j u,  phi1(x) = expm1(x)/x,

i.e. affine in F_p and in f_c, evaluated for every sample of every run in one numpy pass.
For the double model the whole shaft uses the parameter set of the rotation state *at the
sample's time* (from the run's rotation-velocity series; without one, a duty-cycled segment
mixes the two sets' forces by its duty fraction, a time average). The optimiser starts from
the best point of a grid in mu with F_p and f_c from non-negative linear least squares.
``f_shear`` is then the mean predicted peak f_perp of the shapes at the labelled shearing
depths of the fitting runs (``force.shape_cost``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from .. import force
from ..errors import InputError
from ..params import ForceParams
from .least_squares import FitResult, active_bounds, pack, phi1, solve, to_params, unpack, values_of
from .rundata import Run, common_kappa_max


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
        e = mu * self.length * phi1(a) * np.exp(A_seg)
        ce = np.concatenate([[0.0], np.cumsum(e)])
        C_seg = ce[:-1] - ce[self.first]
        b = mu * self.kappa[self.seg] * self.u
        ea = np.exp(A_seg[self.seg])
        return ea * np.exp(np.minimum(b, 700.0)), ea * mu * self.u * phi1(b) + C_seg[self.seg]

    def predict(self, v: np.ndarray) -> np.ndarray:
        """Insertion force (mN) per sample for values (F_rot, F_norot, mu_rot, mu_norot, f_c)."""
        with np.errstate(over="ignore", invalid="ignore"):
            A, B = self.unit_terms(v[2])
            out = A * v[0] + B * v[4]
            if v[1] != v[0] or v[3] != v[2]:
                A2, B2 = (A, B) if v[3] == v[2] else self.unit_terms(v[3])
                out = (1.0 - self.w) * out + self.w * (A2 * v[1] + B2 * v[4])
        return out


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
    sol, nfev = solve(lambda th: design.predict(unpack(th, model)) - design.y, inits, model,
                       x_scale=1.0, max_nfev=400 * th0.size)
    v = unpack(sol.x, model)
    shear = estimate_f_shear(runs, to_params(v, model, kmax, None), curvature) if f_shear is None else f_shear
    params = to_params(v, model, kmax, shear)
    return FitResult(params, "force", float(sol.cost), math.sqrt(2 * sol.cost / design.size), design.size,
                     nfev, len(inits), bool(sol.success), str(sol.message), tuple(r.name for r in runs),
                     time.perf_counter() - t0, active_bounds(sol.x, model))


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


def predict_forces(run: Run, params: ForceParams, curvature: str = "commanded") -> np.ndarray:
    """Predicted insertion force (mN) at each of the run's force samples."""
    return ForceDesign([run], curvature).predict(values_of(params))
