"""The fit a command names: ``method`` (force or shear) and ``model`` (single or double)."""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import InputError
from .force_fit import fit_force
from .least_squares import MODELS, FitResult
from .rundata import Run
from .shear_fit import fit_shear
from .shear_probability import fit_shear_probability

METHODS = ("force", "shear", "shear-probability")
"""What ``needle-ompl fit --method`` takes."""


def fit(runs: Sequence[Run], method: str, model: str, **kw) -> FitResult:
    """Fit ``runs`` by ``method`` (:data:`METHODS`) with ``model`` (:data:`.least_squares.MODELS`);
    ``kw`` goes to :func:`.force_fit.fit_force`, :func:`.shear_fit.fit_shear` or
    :func:`.shear_probability.fit_shear_probability` (which also takes ``params``)."""
    if model not in MODELS:
        raise InputError("--model", "", f"must be one of {', '.join(MODELS)}, got {model!r}")
    if method == "force":
        kw.pop("f_shear", None)
        kw.pop("params", None)
        return fit_force(runs, model, **kw)
    if method == "shear-probability":
        return fit_shear_probability(runs, model, **kw)
    kw.pop("params", None)
    if method == "shear":
        return fit_shear(runs, model, **kw)
    raise InputError("--method", "", f"must be one of {', '.join(METHODS)}, got {method!r}")
