"""Refinement's dense algebra on one BLAS thread: the same round-off on any machine.

SLSQP's steps (scipy's compiled routine calls BLAS and LAPACK) on programs of some ten
variables and a hundred rows gain nothing from threads, and a multi-threaded BLAS sums in
another order: the same plan refined with OMP_NUM_THREADS set and unset, or on machines of
different core counts, could end in different local minima. :data:`one_thread`, a decorator,
holds every loaded BLAS to one thread during the call and restores it after (threadpoolctl;
some 40 us a call).
"""

from __future__ import annotations

import scipy.optimize  # noqa: F401  (loads scipy's BLAS before the controller lists libraries)
from threadpoolctl import ThreadpoolController

one_thread = ThreadpoolController().wrap(limits=1, user_api="blas")
