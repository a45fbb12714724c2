"""numba for the kernels, started without scipy.linalg; scipy's compiled modules loaded alone.

Every module with compiled kernels imports ``numba`` from here. numba's first compile or cache
load in a process imports its implementation registries, and the linear-algebra one
(``numba.np.linalg``, with ``numba.np.arraymath``) checks for a BLAS by importing
``scipy.linalg.cython_blas``: the usual import runs ``scipy.linalg``'s package initialisation
first (every decomposition and scipy's array-API layer, which imports numpy.f2py and
numpy.testing: some 0.1-0.2 s of every command's setup), of which numba needs nothing but the
table of BLAS entry points (a kernel that calls BLAS looks its functions up there by module
name). So just before ``numba.np.linalg`` is first imported, a one-shot finder on
``sys.meta_path`` loads that extension module from its file alone under its own name
(:func:`extension_alone`), and numba's check finds it imported; a later ``import
scipy.linalg`` initialises the package around the same module object. The table is loaded
then, not when this module is imported: with it comes scipy's OpenBLAS, whose threads a
process that runs no kernel would start for nothing.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numba

__all__ = ["extension_alone", "numba"]

BLAS_TABLE = "scipy.linalg.cython_blas"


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


class _BlasTableFirst(importlib.abc.MetaPathFinder):
    """Loads :data:`BLAS_TABLE` alone when ``numba.np.linalg`` is about to be imported, then
    leaves ``sys.meta_path``; finds nothing itself (the import goes on as usual)."""

    def find_spec(self, fullname: str, path: object, target: object = None) -> None:
        if fullname == "numba.np.linalg":
            with contextlib.suppress(ValueError):
                sys.meta_path.remove(self)
            with contextlib.suppress(ImportError):  # then numba imports scipy.linalg itself
                extension_alone(BLAS_TABLE)


if "numba.np.linalg" not in sys.modules:
    sys.meta_path.insert(0, _BlasTableFirst())
