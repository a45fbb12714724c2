"""The likelihood of a run's labelled shearing depth under a log-normal shear threshold.

ln T ~ N(mu, s^2) (mu = ln median), F its CDF. Under a force model, a run with the threshold T
shears at the depth D(T) = inf{x : M(x) > T}, M the running peak f_perp
(:mod:`.peak_curve`), so P(D <= x) = F(M(x)): D has a density where M rises smoothly and a
point mass F(M(x+)) - F(M(x-)) where M jumps (a segment of the other rotation state starts).
The labelled depth is l = D + e, e ~ N(0, sigma^2) (``shear_depth_sd``). A run's likelihood:

- sheared, sigma > 0: p(l) = sum over the cells (x_{i-1}, x_i] of M's nodes of
  [F(M_i) - F(M_{i-1})] w_i, where w_i is the label's error density averaged over the cell,
  [Phi((l - x_{i-1})/sigma) - Phi((l - x_i)/sigma)] / (x_i - x_{i-1}) (depth uniform within a
  cell; a zero-width cell, a jump, weighs phi_sigma(l - x_i)), plus the mass F(M(0+)) at depth 0.
  The nodes are ``min(STEP, sigma / CELLS_PER_SD)`` apart within ``WINDOW_SDS`` sigma of l
  (further cells weigh < e^-50 of the nearest) and at every segment end; along the whole
  insertion if M is flat in that window (a label where the model says no run shears);
- sheared, sigma = 0: the limit: at a jump the interval mass F(M(l+)) - F(M(l-)); elsewhere the
  threshold is M(l) exactly, density f(M(l)) (the depth's Jacobian M'(l) does not depend on
  (mu, s) and is left out);
- never sheared: right-censored, 1 - F(M(L)) with M(L) the whole insertion's bottleneck.

Every term is a sum of (log mass + log weight) terms, evaluated in log space with stable
differences of Phi, so labels far in a tail stay finite.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr, ndtr

from ..errors import InputError
from ..params import ForceParams
from .peak_curve import PeakCurve, peak_curve
from .rundata import Run

STEP = 0.1
"""mm: the widest cell of M's nodes near a label."""
CELLS_PER_SD = 10
"""Cells per label sd (the cell-uniform depth's error is about (cell / sigma)^2 / 24)."""
WINDOW_SDS = 10.0
"""Label sds either side of the label that the sum covers."""


def log_phi_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ln(Phi(b) - Phi(a)) for a <= b (-inf where a == b), accurate in both tails."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    out = np.empty(a.shape)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        low = b <= 0.0
        high = a >= 0.0
        mid = ~(low | high)
        lb, la = log_ndtr(b[low]), log_ndtr(a[low])
        out[low] = lb + np.log1p(-np.exp(la - lb))
        la, lb = log_ndtr(-a[high]), log_ndtr(-b[high])
        out[high] = la + np.log1p(-np.exp(lb - la))
        out[mid] = np.log(ndtr(b[mid]) - ndtr(a[mid]))
    return np.where(a >= b, -np.inf, out)


@dataclass(frozen=True)
class Terms:
    """What the runs give the likelihood, fixed by the force model (none depends on (mu, s)).

    ``lo``, ``hi`` (mN/mm; 0 and inf allowed) and ``log_weight``: one row per term, ``run`` its
    run's index; a run's likelihood is sum over its rows of (F(hi) - F(lo)) e^log_weight.
    ``exact`` (mN/mm): thresholds observed exactly (sigma = 0 off a jump), one per such run.
    ``kinds``: per run "depth", "interval", "exact" or "censored"; ``at_label``: per sheared
    run M at its label (mN/mm, a starting point for the fit).
    """

    run: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    log_weight: np.ndarray
    exact: np.ndarray
    kinds: tuple[str, ...]
    at_label: np.ndarray

    def count(self, kind: str) -> int:
        return sum(k == kind for k in self.kinds)


def _cells(curve: PeakCurve, label: float, sd: float) -> tuple[np.ndarray, ...]:
    """(lo, hi, log weight) of a sheared run's cells with positive mass, the depth-0 mass first."""
    x, m = curve.depth, curve.peak
    lo = np.concatenate([[0.0], m[:-1]])
    hi = m
    width = np.diff(x, prepend=0.0)
    with np.errstate(divide="ignore"):
        point = -0.5 * ((label - x) / sd) ** 2 - math.log(sd * math.sqrt(2.0 * math.pi))
        spread = log_phi_diff((label - x) / sd, (label - (x - width)) / sd) - np.log(np.where(width > 0,
                                                                                            width, 1.0))
    w = np.where(width > 0.0, spread, point)
    keep = hi > lo
    return lo[keep], hi[keep], w[keep]


def run_terms(runs: Sequence[Run], params: ForceParams, curvature: str = "commanded") -> Terms:
    """The likelihood's terms for ``runs`` under ``params`` (module docstring)."""
    rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    exact: list[float] = []
    kinds: list[str] = []
    at_label: list[float] = []
    for i, r in enumerate(runs):
        kap, ell = r.curvature(curvature), r.length
        where = r.source or r.name
        if r.shear_depth is None:
            top = peak_curve(kap, ell, params, STEP, (0.0, 0.0)).largest
            rows.append((i, np.array([top]), np.array([np.inf]), np.zeros(1)))
            kinds.append("censored")
            continue
        label, sd = float(r.shear_depth), r.depth_sd
        if sd == 0.0:
            lo, hi = peak_curve(kap, ell, params, STEP, (label, label)).at(label)
            at_label.append(hi)
            if hi > lo:
                rows.append((i, np.array([lo]), np.array([hi]), np.zeros(1)))
                kinds.append("interval")
            elif hi > 0.0:
                exact.append(hi)
                kinds.append("exact")
            else:
                raise InputError(where, "shear_depth", "the model's peak f_perp at this depth is 0: "
                                 "the run cannot shear there")
            continue
        step = min(STEP, sd / CELLS_PER_SD)
        window = (label - WINDOW_SDS * sd, label + WINDOW_SDS * sd)
        curve = peak_curve(kap, ell, params, step, window)
        at_label.append(float(np.interp(label, curve.depth, curve.peak)))
        near = curve.peak[(curve.depth >= window[0]) & (curve.depth <= window[1])]
        if np.ptp(near) == 0.0:   # M flat near the label: the nearest rise needs fine cells too
            curve = peak_curve(kap, ell, params, step)
        lo, hi, w = _cells(curve, label, sd)
        if lo.size == 0:
            raise InputError(where, "shear_depth", "the model's peak f_perp is 0 along the whole run: "
                             "it cannot shear")
        rows.append((i, lo, hi, w))
        kinds.append("depth")
    rows.append((-1, np.zeros(0), np.zeros(0), np.zeros(0)))
    return Terms(np.concatenate([np.full(lo.size, i) for i, lo, _, _ in rows]),
                 np.concatenate([lo for _, lo, _, _ in rows]),
                 np.concatenate([hi for _, _, hi, _ in rows]),
                 np.concatenate([w for _, _, _, w in rows]), np.array(exact, float), tuple(kinds),
                 np.array(at_label, float))


def log_density(x: np.ndarray, log_median: float, log_sd: float) -> np.ndarray:
    """ln of the log-normal density at thresholds ``x`` (mN/mm) for ln T ~ N(ln m, s^2):
    -z^2 / 2 - ln sqrt(2 pi) - ln s - ln x, z = (ln x - ln m) / s."""
    z = (np.log(x) - log_median) / math.exp(log_sd)
    return -0.5 * z**2 - 0.5 * math.log(2.0 * math.pi) - log_sd - np.log(x)


def log_likelihood(log_median: float, log_sd: float, terms: Terms) -> float:
    """log L at (ln m, ln s): the exact thresholds' log-normal log densities plus, per other
    run, ln sum_rows (F(hi) - F(lo)) e^log_weight (log-sum-exp)."""
    s = math.exp(log_sd)
    total = 0.0
    if terms.exact.size:
        total += float(np.sum(log_density(terms.exact, log_median, log_sd)))
    if terms.run.size:
        with np.errstate(divide="ignore"):
            za = (np.log(terms.lo) - log_median) / s
            zb = (np.log(terms.hi) - log_median) / s
        v = log_phi_diff(za, zb) + terms.log_weight
        starts = np.flatnonzero(np.diff(terms.run, prepend=-1))
        top = np.maximum.reduceat(v, starts)
        safe = np.where(np.isfinite(top), top, 0.0)
        sums = np.add.reduceat(np.exp(v - np.repeat(safe, np.diff(np.append(starts, v.size)))), starts)
        with np.errstate(divide="ignore"):
            total += float(np.sum(safe + np.log(sums)))
    return total
