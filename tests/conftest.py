"""The suite on several cores (pytest-xdist, ``--dist loadgroup``: scripts/test.sh).

A module-scoped fixture is built once per worker that runs a test using it (a session-scoped
one too): the tests of a module that use one of its module-scoped fixtures (a plan, a written
scene, a browser) or of the suite's session-scoped ones (the docs site, the OpenIGTLink example
programs) are one ``xdist_group``, so one worker builds it, once; the module's other tests go to
any worker.
xdist hands out the groups first (largest first), then the single tests in collection order:
the single tests marked ``slow`` are moved to the front of that order, so that no long test
starts last while the other worker sits idle.

The compiled kernels are in numba's cache before the workers start: scripts/setup.sh runs
``needle-ompl warm`` after any source change, so the workers and the commands the tests run load
them instead of each compiling them at the same time.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _uses_a_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a module-scoped fixture, or a session-scoped one of the suite's own
    (pytest's, such as ``tmp_path_factory``, have no base id)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope == "module" or (d.scope == "session" and d.baseid)
               for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _uses_a_module_fixture(item) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
    # a stable sort: the grouped tests keep their order (their module fixture is built once)
    def slow_single(it: pytest.Item) -> bool:
        return it.get_closest_marker("slow") is not None and it.get_closest_marker("xdist_group") is None

    items.sort(key=lambda it: not slow_single(it))
