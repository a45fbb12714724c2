"""Test-session settings.

OMPL 2.0.1's nanobind bindings print "nanobind: leaked ..." reports at interpreter
finalisation whenever a Python planner, goal or callback references its SpaceInformation (a
reference cycle through C++ that Python's GC cannot see). The reports are harmless but bury
pytest's summary, so the session ends with os._exit after pytest has finished, keeping its
exit status.
"""

from __future__ import annotations

import os
import sys

import pytest

_exit_status = {"code": 0}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_status["code"])
