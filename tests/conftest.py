"""The suite on several cores (pytest-xdist, ``--dist loadgroup``: scripts/test.sh).

A module-scoped fixture is built once per worker that runs a test using it: the tests of a
module that use one of its module-scoped fixtures (a plan, a written scene, a browser) are one
``xdist_group``, so one worker builds it, once; the module's other tests go to any worker.
"""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        module = item.nodeid.split("::", 1)[0]
        shared = any(d.scope == "module" for defs in info.name2fixturedefs.values() for d in defs)
        if shared and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(module))
