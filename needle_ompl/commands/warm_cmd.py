"""`needle-ompl warm`: compile every kernel the commands run and store it in numba's cache.

A fresh install has no compiled code: the first ``plan`` would spend its setup compiling the
search's and refinement's kernels (some 10 s of one core), the first ``simulate`` or ``risk``
the closed loop's, the first segmentation scene the distance field's. This command compiles
them all once, as the commands themselves call them (the same argument types, so the same
specialisations), spread over processes: :data:`JOBS` are independent groups of kernels,
the largest first, run ``--jobs`` at a time in fresh interpreters. Each kernel is cached
beside its source (numba ``cache=True``), so every later process loads it in milliseconds;
``scripts/setup.sh`` runs this after installing the package.

The same goes for Python's own compiled code: with ``PYTHONDONTWRITEBYTECODE`` set (as many
container images and CI runners do) and an installer that writes none, every process would
compile each module it imports from source, over a second of CPU before a plan starts its setup. So each
job also writes the bytecode (``__pycache__/*.pyc``) of every module it imported that has none
or a stale one (the installed packages' and this package's, not the base interpreter's), and
the command then writes this package's own, every command module included.
"""

from __future__ import annotations

import argparse
import compileall
import importlib
import os
import py_compile
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib.resources import files
from multiprocessing import get_context
from pathlib import Path
from types import ModuleType

from ..errors import InputError

SPHERES = str(files("needle_ompl.scenes") / "default.yaml")
SEGMENTATION = str(files("needle_ompl.scenes") / "lung_phantom" / "scene.yaml")


def _problem(scene_file: str, objective: str = "force"):
    from .. import scene as scene_mod
    from ..problem import NeedleProblem

    return NeedleProblem(scene_mod.load(scene_file), objective)


def refinement() -> None:
    """Refinement's chain program and SLSQP (:func:`needle_ompl.planners.refine.warm`)."""
    from ..planners.refine import warm

    warm(_problem(SPHERES))


def search() -> None:
    """RG-RRT's search and the sphere world's checks, with either objective."""
    from ..driver import planning
    from ..scene import load

    scene = load(SPHERES)
    for objective in ("force", "length"):
        planning.plan(scene, objective, "rgrrt", seed=0, refine=False, iterations=50)


def closed_loop() -> None:
    """The closed loop's kernels: sensing, local correction, tree replanning, outcome."""
    from ..driver import planning
    from ..scene import load
    from ..simulation.controller import LOCAL_REPLAN_EVERY, Loop
    from ..simulation.needle import Uncertainty
    from ..simulation.outcome import outcome
    from ..simulation.run import simulate

    result = planning.plan(load(SPHERES), "force", "rgrrt", seed=0, refine=False, iterations=2000)
    if result.path is None:
        raise RuntimeError(f"no plan on {SPHERES} to execute")
    problem = _problem(SPHERES)
    noise = Uncertainty(0.15, 0.1, 0.05, 0.3)
    for loop in (Loop(LOCAL_REPLAN_EVERY, 0.05, local=True), Loop(2.0, 0.05)):
        executed = simulate(problem, result.path, noise, loop, seed=0)
        outcome(problem, executed.path)


def segmentation() -> None:
    """A segmentation world's distance field and its checks (the lung phantom)."""
    _problem(SEGMENTATION).warm()


def voxels() -> None:
    """The voxel kernels in every array layout the commands hand them: the ball-against-voxels
    check (:func:`needle_ompl.anatomy.ball_voxels.balls_clear`) on label data in C or Fortran
    order (NIfTI's), writable or read-only (memory-mapped from the field cache) or a strided
    view; a field's largest differences on a written and a read-only grid; the body's hole
    filling and the skin's ray exit (:func:`needle_ompl.anatomy.body.depth_field`)."""
    import numpy as np

    from ..anatomy.ball_voxels import balls_clear
    from ..anatomy.body import depth_field, fill_axial
    from ..anatomy.distance_field import max_differences

    def read_only(a: np.ndarray) -> np.ndarray:
        a = a.copy(order="K")
        a.flags.writeable = False
        return a

    labels = np.zeros((4, 4, 4), np.uint8)
    labels[1:3, 1:3, 1:3] = 1
    fortran = np.asfortranarray(labels)
    strided = np.zeros((4, 4, 8), np.uint8)[:, :, ::2]
    for data in (labels, read_only(labels), fortran, read_only(fortran), strided):
        balls_clear(data, np.eye(4), np.array([1]), np.zeros((1, 3)), 1.0)
    grid = labels.astype(np.float32)
    for field in (grid, read_only(grid)):
        max_differences(field)
    fill_axial(labels.astype(bool), np.eye(4))
    depth_field(labels.astype(bool), np.eye(4), "warm").ray_exit(np.full(3, 1.5), np.array([0.0, 0.0, 1.0]),
                                                                 10.0)


JOBS = {"refinement": refinement, "closed-loop": closed_loop, "segmentation": segmentation,
        "search": search, "voxels": voxels}
"""Name -> job, the longest first (they are handed out in this order; the closed loop plans,
so the search's kernels are mostly cached by the time their own job runs)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="processes compiling at once (default: every core)")
    parser.add_argument("--only", choices=tuple(JOBS), action="append",
                        help="compile this group only (repeatable; default: all)")


def _timed(name: str) -> tuple[str, float, float]:
    """(name, wall s, CPU s) of one job, the bytecode of what it imported written."""
    t0, c0 = time.perf_counter(), time.process_time()
    JOBS[name]()
    _write_bytecode()
    return name, time.perf_counter() - t0, time.process_time() - c0


def _write_bytecode(modules: Iterable[ModuleType] | None = None) -> int:
    """Write the bytecode of every module of ``modules`` (default: every one imported) outside
    the base interpreter whose cached bytecode is missing or older than its source; how many
    were written."""
    base = Path(sys.base_prefix).resolve()
    written = 0
    for module in list(sys.modules.values()) if modules is None else modules:
        spec = getattr(module, "__spec__", None)
        source, cached = getattr(spec, "origin", None), getattr(spec, "cached", None)
        if not (source and cached and source.endswith(".py")) or Path(source).resolve().is_relative_to(base):
            continue
        try:
            if os.stat(cached).st_mtime >= os.stat(source).st_mtime:
                continue
        except FileNotFoundError:
            pass
        try:
            py_compile.compile(source, cached, doraise=True)
            written += 1
        except (OSError, py_compile.PyCompileError):  # a read-only install keeps compiling in memory
            pass
    return written


def _package_bytecode() -> None:
    """This package's bytecode, every module (the commands' too, which no job imports)."""
    import needle_ompl

    for folder in needle_ompl.__path__:
        compileall.compile_dir(folder, quiet=2)
    for sub in ("planners", "costs", "scenes"):  # folders mapped beside the package (pyproject.toml)
        for folder in importlib.import_module(f"needle_ompl.{sub}").__path__:
            compileall.compile_dir(folder, quiet=2)


def run(args: argparse.Namespace) -> int:
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise InputError("--jobs", "", f"must be >= 1, got {jobs}")
    names = args.only or list(JOBS)
    t0 = time.perf_counter()
    # a fresh interpreter per job: OMPL's random generator takes one seed per process
    with ProcessPoolExecutor(min(jobs, len(names)), mp_context=get_context("spawn"),
                             max_tasks_per_child=1) as pool:
        for done in as_completed([pool.submit(_timed, name) for name in names]):
            name, seconds, cpu = done.result()
            print(f"  {name}: {seconds:.1f} s ({cpu:.1f} s CPU)", file=sys.stderr)
    _package_bytecode()
    print(f"warm: {len(names)} kernel groups compiled and cached in {time.perf_counter() - t0:.1f} s "
          f"({min(jobs, len(names))} processes)")
    return 0
