"""numba for the kernels, started without scipy.linalg; scipy's compiled modules loaded alone.

Every module with compiled kernels imports ``numba`` from here. numba's first compile or cache
load in a process imports its implementation registries, and the linear-algebra one checks
for a BLAS by importing ``scipy.linalg.cython_blas``: the usual import runs ``scipy.linalg``'s
package initialisation first (every decomposition and scipy's array-API layer, which imports
numpy.f2py and numpy.testing: some 0.1-0.2 s of every command's start), of which numba needs
nothing but the table of BLAS entry points (a kernel that calls BLAS looks its functions up
there by module name). :func:`extension_alone` loads that extension module from its file
under its own name before any kernel runs, so numba finds it imported; a later
``import scipy.linalg`` initialises the package around the same module object.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numba

__all__ = ["extension_alone", "numba"]


def extension_alone(name: str) -> ModuleType:
    """The compiled module ``name`` of scipy (dotted, e.g. ``scipy.linalg.cython_blas``): the
    one imported already, or loaded from its file without importing the packages above it,
    and entered in ``sys.modules`` under ``name``. ImportError when scipy has no such file."""
    if name in sys.modules:
        return sys.modules[name]
    top, *packages, leaf = name.split(".")
    folder = Path(importlib.util.find_spec(top).origin).parent.joinpath(*packages)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        file = folder / f"{leaf}{suffix}"
        if file.exists():
            spec = importlib.util.spec_from_file_location(name, file)
            module = sys.modules[name] = importlib.util.module_from_spec(spec)
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
            return module
    raise ImportError(f"{name} not found under {folder}")


extension_alone("scipy.linalg.cython_blas")
