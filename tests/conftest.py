"""The suite on several cores (pytest-xdist, ``--dist loadgroup``: scripts/test.sh).

A module-scoped fixture is built once per worker that runs a test using it: the tests of a
module that use one of its module-scoped fixtures (a plan, a written scene, a browser) are one
``xdist_group``, so one worker builds it, once; the module's other tests go to any worker.
xdist hands out the groups first (largest first), then the single tests in collection order:
the single tests marked ``slow`` are moved to the front of that order, so that no long test
starts last while the other worker sits idle.

Before the workers start, ``needle-ompl warm`` runs unless the planner's ahead-of-time twins are
built and fresh (scripts/setup.sh runs it after any source change): every worker and every
command a test runs then loads compiled kernels instead of each compiling them at the same time.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def pytest_sessionstart(session: pytest.Session) -> None:
    """On the controller of a run on several workers (xdist starts them after this hook)."""
    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    from needle_ompl import aot

    if aot.built():
        return
    warm = subprocess.run([sys.executable, "-m", "needle_ompl.cli", "warm"], cwd=ROOT, timeout=900,
                          capture_output=True, text=True)
    if warm.returncode != 0:
        raise pytest.UsageError(f"loading the compiled kernels failed:\n{warm.stderr}")


def _uses_a_module_fixture(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope == "module" for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _uses_a_module_fixture(item) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
    # a stable sort: the grouped tests keep their order (their module fixture is built once)
    def slow_single(it: pytest.Item) -> bool:
        return it.get_closest_marker("slow") is not None and it.get_closest_marker("xdist_group") is None

    items.sort(key=lambda it: not slow_single(it))
