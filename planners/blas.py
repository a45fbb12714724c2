"""Refinement's dense algebra on one BLAS thread: the same round-off on any machine.

SLSQP's steps (scipy's compiled routine calls BLAS and LAPACK) on programs of some ten
variables and a hundred rows gain nothing from threads, and a multi-threaded BLAS sums in
another order: the same plan refined with OMP_NUM_THREADS set and unset, or on machines of
different core counts, could end in different local minima. :data:`one_thread`, a decorator,
holds every loaded BLAS to one thread during the call and restores it after (threadpoolctl;
some 40 us a call). A process that pinned every BLAS to one thread before loading any (the
CLI does, and says so with :data:`MARK`, which its worker processes inherit) has nothing to
hold: there the decorator calls through, and threadpoolctl (0.1 s to load and list the
libraries) is never imported.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any

PINNED = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables that, all set to 1, hold OpenBLAS, MKL and OpenMP to one thread."""

MARK = "NEEDLE_OMPL_BLAS_PINNED"
"""Set to 1 by a process that set :data:`PINNED` to 1 before it loaded numpy (a setting made
after a BLAS has loaded does not reach it, so the variables alone prove nothing)."""


def pin_before_loading() -> None:
    """Pin every BLAS to one thread unless the environment says otherwise, and mark it when all
    are pinned and no BLAS is loaded yet (numpy not imported: a caller that runs the CLI in a
    process that has loaded it, as a test does, still limits its BLAS per call)."""
    for name in PINNED:
        os.environ.setdefault(name, "1")
    if all(os.environ[name] == "1" for name in PINNED) and "numpy" not in sys.modules:
        os.environ[MARK] = "1"


def pinned() -> bool:
    """Whether this process (or the one it came from) pinned every BLAS before loading any."""
    return os.environ.get(MARK) == "1" and all(os.environ.get(name) == "1" for name in PINNED)


@functools.cache
def _limiter() -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    import scipy.optimize  # noqa: F401  (loads scipy's BLAS before the controller lists libraries)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController().wrap(limits=1, user_api="blas")


def one_thread(func: Callable[..., Any]) -> Callable[..., Any]:
    """``func`` run with every loaded BLAS held to one thread (see the module's docstring)."""

    @functools.wraps(func)
    def call(*args: Any, **kwargs: Any) -> Any:
        if pinned():
            return func(*args, **kwargs)
        return _limiter()(func)(*args, **kwargs)

    return call
