"""SLSQP's reverse-communication loop, driven directly (scipy's compiled ``slsqp`` routine).

``scipy.optimize.minimize(method="SLSQP")`` wraps every call of the objective, its gradient,
the constraints and their Jacobian in checking and copying layers that cost as much as the
small programs of refinement themselves (some ten variables, a hundred constraints); this
loop hands the routine the caller's arrays, filled in place. The routine (Kraft's SLSQP as
scipy 1.16+ ships it) asks by its ``mode``: 1 for f(x) and c(x), -1 for grad f(x) and the
constraints' Jacobian; 0 or a positive exit mode ends it. Inequality constraints only:
c(x) >= 0 row-wise.

The routine's extension module is loaded from its file alone: importing it the usual way runs
``scipy.optimize``'s package initialisation first (every optimiser, scipy.sparse and
scipy.linalg: some 0.3 s), of which it needs nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import numpy as np

from ..jit import extension_alone

MODULE = "scipy.optimize._slsqplib"  # scipy >= 1.16 (pyproject.toml)


def _routine_module() -> ModuleType:
    """scipy's compiled SLSQP module (the one already imported, or loaded from its file)."""
    try:
        return extension_alone(MODULE)
    except ImportError as exc:
        raise ImportError(f"{exc}: needle-ompl needs scipy >= 1.16") from None


slsqp = _routine_module().slsqp


def minimize_slsqp(values: Callable[[np.ndarray, np.ndarray], float],
                   gradients: Callable[[np.ndarray, np.ndarray, np.ndarray], None],
                   x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, m: int, max_iterations: int,
                   ftol: float, callback: Callable[[np.ndarray], bool]) -> np.ndarray:
    """min f(x) subject to c(x) >= 0 (m rows) and lower <= x <= upper (NaN: unbounded).

    ``values(x, c)`` returns f(x) and writes c(x) into ``c``; ``gradients(x, g, C)`` writes
    grad f into ``g`` (n,) and dc/dx into ``C`` (m, n). ``callback(x)`` runs after every
    major iteration and stops the loop by returning True. Returns the last iterate."""
    n = x0.size
    x = np.clip(np.asarray(x0, float), np.nan_to_num(lower, nan=-np.inf), np.nan_to_num(upper, nan=np.inf))
    state = {"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0, "h3": 0.0, "h4": 0.0,
             "t": 0.0, "t0": 0.0, "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0, "reset": 0,
             "iter": 0, "itermax": int(max_iterations), "line": 0, "m": m, "meq": 0, "mode": 0, "n": n}
    size = n * (n + 1) // 2 + 3 * m * n + 9 * m + 8 * n * n + 35 * n + 28
    if m == 0:
        size += 2 * n * (n + 1)
    buffer = np.zeros(max(size, 1))
    indices = np.zeros(max(m + 2 * n + 2, 1), dtype=np.int32)
    mult = np.zeros(max(1, m + 2 * n + 2))
    C = np.zeros((max(1, m), n), order="F")
    c = np.zeros(max(1, m))
    g = np.zeros(n)
    f = values(x, c)
    gradients(x, g, C)
    iteration = 0
    while True:
        slsqp(state, f, g, C, c, x, mult, lower, upper, buffer, indices)
        mode = state["mode"]
        if mode == 1:
            f = values(x, c)
        elif mode == -1:
            gradients(x, g, C)
        if state["iter"] > iteration:
            iteration = state["iter"]
            if callback(x):
                break
        if abs(mode) != 1:
            break
    return x
