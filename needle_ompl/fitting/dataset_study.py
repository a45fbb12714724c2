"""The dataset-size study (the paper's fig:multifit-tau): tau_D against the fitting-set size.

For each size d, ``repeats`` fits on d random labelled runs (the same subsets for every
model), each judged by tau_D over all labelled runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .methods import fit
from .ranking import tau_d
from .rundata import Run
from .shear_fit import predict_shear_depths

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
