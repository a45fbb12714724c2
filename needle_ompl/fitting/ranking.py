"""Similarity-weighted Kendall tau_D between labelled and predicted shearing depths.

For runs i < j with labelled (true) depths t and predicted depths p,

    D_ij = |t_i - t_j|,    K_D = sum_{i<j} D_ij sigma_ij,    tau_D = 1 - 2 K_D / sum_{i<j} D_ij,

where sigma_ij = 1 when p orders the pair opposite to t, 0 when it orders it the same way and
1/2 when p ties the pair. Equivalently tau_D = sum_{i<j} (t_j - t_i) sign(p_j - p_i) / sum D_ij.
Perfect order gives +1, full reversal -1; with every D_ij = 1 (``distance="unit"``) tau_D is
the ordinary Kendall tau (tau-a; tau-b when nothing ties).

**Erratum.** The paper prints tau_D = 2 - K_D / sum D_ij, which maps perfect order to 2 and
full reversal to 1, contradicting its own "between -1 and 1"; the normalisation used here,
1 - 2 K_D / sum D_ij, is the one that does map them to +1 and -1.

**Never-shears.** A prediction of "never shears" (``None``, NaN or +inf) ranks after every
finite depth; two never-shears tie (half a discordant pair, when their true depths differ).
Runs without a labelled depth cannot be placed in the true order and must be left out by the
caller (:func:`labelled_pairs` helps).

**p-value.** One-sided permutation test of the null "the predicted order is random": the
statistic is tau_D over every permutation of the predictions against the fixed labels --
exactly, over all n! orders, for n <= 8; otherwise over ``n_permutations`` random orders drawn
with ``seed`` and p = (1 + #{tau_perm >= tau_obs}) / (1 + n_permutations), which can never
be below 1 / (1 + n_permutations).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

EXACT_MAX_N = 8
"""Up to this many runs the p-value enumerates every permutation."""
DEFAULT_PERMUTATIONS = 9999
"""Random orders of the Monte Carlo p-value (its smallest possible value is 1e-4)."""
_TOL = 1e-12


@dataclass(frozen=True)
class TauResult:
    """tau_D, its one-sided permutation p-value, how many runs it ranked, and how p was found."""

    tau_D: float
    p_value: float
    n: int
    exact: bool
    n_permutations: int
    p_normal: float = math.nan
    """Normal approximation from the permutation distribution's mean and sd (for comparison
    with the paper's tiny p-values; poor for small n and in the far tail)."""


def _predicted(pred: Sequence[float | None] | np.ndarray) -> np.ndarray:
    """Predictions as floats with every never-shears (None, NaN, +inf) as +inf."""
    out = np.array([math.inf if v is None else float(v) for v in pred], dtype=float)
    out[np.isnan(out)] = math.inf
    return out


def _checked(true, pred) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(true, dtype=float)
    p = _predicted(pred)
    if t.ndim != 1 or t.shape != p.shape:
        raise ValueError(f"true and predicted must be 1-D and the same length, got {t.shape} and {p.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("true (labelled) depths must be finite; leave unlabelled runs out")
    return t, p


def _pair_weights(t: np.ndarray, distance: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair indices (i < j) and the signed weights w_ij = D_ij sign(t_j - t_i)."""
    i, j = np.triu_indices(t.size, k=1)
    sign = np.sign(t[j] - t[i])
    if distance == "abs":
        w = t[j] - t[i]
    elif distance == "unit":
        w = sign
    else:
        raise ValueError(f"distance must be 'abs' or 'unit', got {distance!r}")
    return i, j, w


def _tau_many(ranks: np.ndarray, i: np.ndarray, j: np.ndarray, w: np.ndarray) -> np.ndarray:
    """tau_D for each row of ``ranks`` (M, n): sum_ij w_ij sign(r_j - r_i) / sum |w_ij|."""
    total = np.abs(w).sum()
    return (np.sign(ranks[:, j] - ranks[:, i]) @ w) / total


def _ranks(p: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank); scipy.stats is imported only when ranking."""
    from scipy.stats import rankdata

    return rankdata(p)


def tau_d(true, pred, distance: str = "abs") -> float:
    """The similarity-weighted Kendall tau_D (NaN when fewer than two labels differ).

    ``distance="unit"`` weights every pair 1 (ordinary Kendall tau) instead of |t_i - t_j|.
    """
    t, p = _checked(true, pred)
    i, j, w = _pair_weights(t, distance)
    if not np.abs(w).sum() > 0:
        return math.nan
    return float(_tau_many(_ranks(p)[None, :], i, j, w)[0])


def kendall_distance(true, pred) -> float:
    """K_D = sum_{i<j} D_ij sigma_ij (sigma = 1 discordant, 1/2 predicted tie, 0 concordant)."""
    t, p = _checked(true, pred)
    i, j, w = _pair_weights(t, "abs")
    ranks = _ranks(p)
    sigma = (1.0 - np.sign(w) * np.sign(ranks[j] - ranks[i])) / 2.0
    return float(np.sum(np.abs(w) * sigma))


def permutation_test(true, pred, *, distance: str = "abs", n_permutations: int = DEFAULT_PERMUTATIONS,
                     seed: int = 0, chunk: int = 2000) -> TauResult:
    """tau_D with its one-sided permutation p-value (exact for n <= 8, else Monte Carlo)."""
    t, p = _checked(true, pred)
    n = t.size
    tau = tau_d(t, p, distance)
    if not math.isfinite(tau):
        return TauResult(math.nan, math.nan, n, False, 0)
    i, j, w = _pair_weights(t, distance)
    ranks = _ranks(p)
    if n <= EXACT_MAX_N:
        perms = np.array(list(itertools.permutations(range(n))), dtype=np.intp)
        taus = _tau_many(ranks[perms], i, j, w)
        hits = int(np.count_nonzero(taus >= tau - _TOL))
        return TauResult(tau, hits / perms.shape[0], n, True, perms.shape[0], _normal_p(tau, taus))
    if n_permutations < 1:
        raise ValueError("n_permutations must be >= 1")
    rng = np.random.default_rng(seed)
    hits = 0
    done = 0
    moments = np.zeros(2)
    while done < n_permutations:
        m = min(chunk, n_permutations - done)
        perms = rng.permuted(np.tile(np.arange(n), (m, 1)), axis=1)
        taus = _tau_many(ranks[perms], i, j, w)
        hits += int(np.count_nonzero(taus >= tau - _TOL))
        moments += (taus.sum(), np.square(taus).sum())
        done += m
    mean = moments[0] / done
    sd = math.sqrt(max(moments[1] / done - mean ** 2, 0.0))
    p_norm = float(ndtr(-(tau - mean) / sd)) if sd > 0 else math.nan
    return TauResult(tau, (1 + hits) / (1 + n_permutations), n, False, n_permutations, p_norm)


def _normal_p(tau: float, taus: np.ndarray) -> float:
    sd = float(taus.std())
    return float(ndtr(-(tau - taus.mean()) / sd)) if sd > 0 else math.nan


def labelled_pairs(true: Sequence[float | None], pred: Sequence[float | None]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Keep only runs with a finite labelled depth; predictions keep their never-shears (+inf)."""
    t = np.array([math.nan if v is None else float(v) for v in true], dtype=float)
    keep = np.isfinite(t)
    return t[keep], _predicted(pred)[keep]
