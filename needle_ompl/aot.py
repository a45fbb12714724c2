"""Ahead-of-time compiled twins of the planner's numba kernels: a plan without numba's start.

A numba kernel, even cached, costs every process numba's first use: its compiler's registries
and, through them, scipy.linalg (some 0.4 s), then each kernel's machine code from the cache
(some 20 ms apiece). The kernels that a plan calls from Python (:data:`KERNELS`: the force
steps, RG-RRT's nearest-node and arc steps, the sphere world's arc check, refinement's chain
program) are also compiled ahead of time by ``needle-ompl warm`` into one extension module
(numba.pycc, the same source and types, the host's CPU); importing it takes under a
millisecond and loads no numba at all.

:func:`twin` gives a Python caller the compiled twin of a kernel when that module is built and
its sources are unchanged since (:data:`STAMPS` beside it records each source file's size and
modification time), else the numba dispatcher itself. Kernels that call kernels keep calling
the dispatchers inside numba code, so every kernel has one source and the two compilations
compute the same numbers (tests/test_aot.py compares them). ``NEEDLE_OMPL_NO_AOT=1`` turns the
twins off.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

PACKAGE = Path(__file__).resolve().parent
NAME = "_kernels_aot"
"""The extension module's name."""

A1, A2, A3, A4 = "f8[::1]", "f8[:, ::1]", "f8[:, :, ::1]", "f8[:, :, :, ::1]"  # C-contiguous
V, M = "f8[:]", "f8[:, :]"  # a point and a frame: any layout (callers pass views and copies)
I1, B1 = "i8[::1]", "b1[::1]"
KERNELS: dict[str, tuple[str, str]] = {
    "proximal_force_scalar": ("needle_ompl.force", "f8(f8, f8, f8, f8, f8)"),
    "edge_step": ("needle_ompl.force", "UniTuple(f8, 3)(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, b1)"),
    "nearest_reachable": ("needle_ompl.planners.rgrrt_tree",
                          f"Tuple((i8, f8, f8, f8))({V}, {A2}, {A3}, {A1}, {A1}, i8, f8, f8, f8, b1, {V}, "
                          "f8)"),
    "backward_arc": ("needle_ompl.planners.rgrrt_tree", f"Tuple(({A1}, {A2}))({A1}, {A2}, f8, f8, f8)"),
    "arc_clear_of_spheres": ("needle_ompl.world.collision", f"b1({V}, {M}, f8, f8, f8, f8, f8, {A2}, {A1})"),
    "chain_ends": ("needle_ompl.planners.refine_kernels", f"Tuple(({A2}, {A3}))({A2}, b1, {A1}, {A2})"),
    "arcs_to_point": ("needle_ompl.planners.refine_kernels", f"Tuple(({A2}, {A1}))({A2}, {A3}, {A1})"),
    "arc_to_point_raw": ("needle_ompl.planners.refine_kernels", f"UniTuple(f8, 4)({V}, {M}, {V})"),
    "chain_samples": ("needle_ompl.planners.refine_kernels",
                      f"Tuple(({A3}, {A3}, {A4}, {A2}, {A3}))({A2}, {A2}, b1, {A1}, {A2}, {I1}, {I1}, {A2}, "
                      f"{A2}, {A3})"),
    "program_rows": ("needle_ompl.planners.refine_kernels",
                     f"Tuple(({A2}, {A2}, {A3}, {A3}, {A4}, {A2}, {A3}, {A2}, {A2}))("
                     f"{A2}, {A2}, {A1}, b1, {A1}, {A2}, {I1}, {I1}, {I1}, {I1}, {I1}, {A2}, {A1}, f8, "
                     f"{A1}, {A1}, f8, f8, f8, f8, f8, {A1}, f8, {A1}, f8, b1, {B1}, {B1}, b1, f8, f8, "
                     f"{A1}, {A1}, {A1}, f8, {I1}, {I1}, {I1}, {A2}, {A2}, {A3}, {A1}, {A1})"),
}
"""Kernel name -> (its module, the numba signature of its twin: the types the planner passes)."""


def folder() -> Path:
    """Where the module is built: ``NUMBA_CACHE_DIR`` when set (as numba's cache), else the
    package's ``__pycache__``."""
    cache = os.environ.get("NUMBA_CACHE_DIR")
    return Path(cache) if cache else PACKAGE / "__pycache__"


def sources() -> list[Path]:
    """The source files the twins are compiled from (their kernels and every kernel they call)."""
    return sorted({Path(importlib.util.find_spec(module).origin) for module, _ in KERNELS.values()})


def stamps() -> dict[str, list[int]]:
    return {str(p): [p.stat().st_size, p.stat().st_mtime_ns] for p in sources()}


STAMPS = f"{NAME}.json"
"""Beside the module: the sources' stamps, Python's and numba's versions when it was built."""


def _versions() -> dict[str, Any]:
    """Python's version and numba's installed package (its size and time stamp: an upgrade
    changes them), read without importing numba."""
    numba_init = Path(importlib.util.find_spec("numba").origin)
    return {"python": sys.version, "numba": [str(numba_init), numba_init.stat().st_mtime_ns]}


@functools.cache
def _module() -> ModuleType | None:
    """The built module, if it is there, fresh and not turned off."""
    if os.environ.get("NEEDLE_OMPL_NO_AOT") == "1":
        return None
    where = folder()
    try:
        recorded = json.loads((where / STAMPS).read_text())
    except (OSError, ValueError):
        return None
    if recorded.get("stamps") != stamps() or recorded.get("versions") != _versions():
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        file = where / f"{NAME}{suffix}"
        if file.exists():
            spec = importlib.util.spec_from_file_location(NAME, file)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            return module
    return None


def twin(kernel: Any) -> Callable[..., Any]:
    """The ahead-of-time twin of the numba dispatcher ``kernel`` (one of :data:`KERNELS`), or
    ``kernel`` itself when none is built, fresh and on."""
    module = _module()
    return kernel if module is None else getattr(module, kernel.py_func.__name__)


def built() -> bool:
    """Whether the twins are in use in this process."""
    return _module() is not None


def build() -> Path:
    """Compile every twin into :func:`folder` (numba.pycc, for this host's CPU) and record the
    sources' stamps; returns the module's path. Needs a C compiler."""
    import importlib as _importlib

    from numba.pycc import CC

    where = folder()
    where.mkdir(parents=True, exist_ok=True)
    before = stamps()
    cc = CC(NAME)
    cc.output_dir = str(where)
    cc.target_cpu = "host"
    for name, (module, signature) in KERNELS.items():
        cc.export(name, signature)(getattr(_importlib.import_module(module), name).py_func)
    (where / STAMPS).unlink(missing_ok=True)
    cc.compile()
    if stamps() != before:
        raise RuntimeError("a kernel source changed while its twin compiled; build again")
    (where / STAMPS).write_text(json.dumps({"stamps": before, "versions": _versions()}))
    _module.cache_clear()
    return next(where / f"{NAME}{s}" for s in importlib.machinery.EXTENSION_SUFFIXES
                if (where / f"{NAME}{s}").exists())
