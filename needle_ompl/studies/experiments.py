"""Studies: the force planner against the length planner on many scenes, parallel and resumable.

A study is a list of jobs (scene index, objective); both objectives of a scene use the same seed
(``seed + index``), so their first solutions coincide (the paper's protocol) and only the
threshold-lowering phase differs. Study kinds:

- ``spheres``: scene i is :func:`random_spheres_scene` (``seed + i``, with the study's
  ``protocol`` choices);
- ``scene``: one scene file planned ``runs`` times with seeds ``seed + i`` (the lung study).

Files in the study folder:

- ``study.json``: the study's definition (kind, envs, time, seed, planner, scene, protocol); ``--resume``
  refuses a folder made by a different definition;
- ``results.jsonl``: one JSON record per finished (scene, objective) run
  (:class:`needle_ompl.studies.jobs.ResultsFile`: an interrupted study loses no finished run). Runs cut
  short by an interrupt are never recorded.

Runs go to local worker processes (spawn; default one per core) or, with ``scheduler``, to a
``dask.distributed`` cluster.
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from . import jobs
from .jobs import ResultsFile

OBJECTIVES = ("force", "length")
RESULTS = "results.jsonl"
STUDY = "study.json"
STUDY_FORMAT = "needle-ompl/study"
RECORD_FORMAT = "needle-ompl/study-run"


@dataclass(frozen=True)
class Study:
    """What a study runs: ``envs`` scenes x both objectives, ``time`` seconds per run."""

    kind: str
    envs: int
    time: float
    seed: int = 0
    planner: str = "rgrrt"
    epsilon: float = 1e-4
    scene: str | None = None
    protocol: dict[str, Any] | None = None
    """Sphere-protocol choices that differ from the default (``spheres`` studies); None: default."""
    risk: bool = False
    """A third arm: the risk objective (:mod:`needle_ompl.simulation.risk_plan`, its default noise)."""
    refine: bool = True
    """Every solution refined (:mod:`needle_ompl.planners.refine`); False: the paper's planner."""

    def objectives(self) -> tuple[str, ...]:
        return (*OBJECTIVES, "risk") if self.risk else OBJECTIVES

    def jobs(self) -> list[tuple[int, str]]:
        return [(i, obj) for i in range(self.envs) for obj in self.objectives()]

    def to_dict(self) -> dict[str, Any]:
        return {"format": STUDY_FORMAT, "version": 1, **asdict(self)}


def check_study(study: Study) -> None:
    """Reject a study that cannot run (one-line InputError naming the option): its options
    (:func:`check_options`) and, for a scene study, its scene file."""
    check_options(study)
    if study.kind == "scene":
        if study.scene is None:
            raise InputError("--scene", "", "a scene study needs a scene file")
        from .. import scene as scene_mod
        from ..tissue_field import field_for

        # validate once, in the parent, which also builds the scene's cached fields (collision,
        # tissue) so that the workers memory-map them instead of each computing its own
        field_for(scene_mod.load(study.scene))


def check_options(study: Study) -> None:
    """Reject a study whose kind, number of scenes or runs, or time budget cannot run."""
    if study.kind not in ("spheres", "scene"):
        raise InputError("study", "kind", f"unknown study kind {study.kind!r}")
    if study.envs < 1:
        flag = "--envs" if study.kind == "spheres" else "--runs"
        raise InputError(flag, "", f"must be >= 1, got {study.envs}")
    if not (math.isfinite(study.time) and study.time > 0):
        raise InputError("--time", "", f"must be a positive number of seconds, got {study.time}")


def refuse_existing(folder: Path, resume: bool) -> None:
    """A study already in ``folder`` continues only with ``--resume``."""
    jobs.refuse_existing(folder / STUDY, resume, "study")


def scene_at(scene_file: str | None, seed: int, index: int, protocol: dict[str, Any] | None):
    """Scene ``index`` of a study or simulation: the random sphere scene of seed ``seed + index``
    (with ``protocol``'s changes) when ``scene_file`` is None, else that file."""
    if scene_file is None:
        from ..scenes.random_spheres import SphereProtocol, random_spheres_scene

        return random_spheres_scene(seed + index, protocol=SphereProtocol.from_dict(protocol))
    return _scene_file(scene_file)


def study_scene(study: Study, index: int):
    """Scene ``index`` of a study."""
    return scene_at(None if study.kind == "spheres" else study.scene, study.seed, index, study.protocol)


@functools.lru_cache(maxsize=4)
def _scene_file(path: str):
    """A scene file read once per worker (scenes are immutable; runs differ only by seed)."""
    from .. import scene as scene_mod

    return scene_mod.load(path)


def run_job(study: Study, index: int, objective: str) -> dict[str, Any]:
    """Plan one (scene, objective) run and return its record (runs in a worker)."""
    from ..driver.planning import plan, plan_to_dict

    t0 = time.perf_counter()
    scene = study_scene(study, index)
    seed = study.seed + index
    if objective == "risk":
        from ..simulation.risk_plan import plan_for_risk

        result = plan_for_risk(scene, study.planner, study.time, seed, study.epsilon, refine=study.refine)
    else:
        result = plan(scene, objective, study.planner, study.time, seed, study.epsilon, refine=study.refine)
    body = plan_to_dict(result, closest=False)
    keep = ("solved", "max_force", "length", "insertion_force", "shear_depth", "trace", "start",
            "segments", "stats", "interrupted", "needle", "force_model")
    return {"format": RECORD_FORMAT, "version": 1, "scene": index, "scene_name": scene.name,
            "objective": objective, "planner": study.planner, "seed": seed, "time_budget": study.time,
            **{k: body.get(k) for k in keep}, "wall_time": time.perf_counter() - t0}


def _worker_init() -> None:
    """A quiet worker (:func:`needle_ompl.studies.jobs.quiet_worker`) with the numba cache loaded by
    planning once."""
    from ..driver.planning import plan
    from ..scenes.random_spheres import random_spheres_scene

    jobs.quiet_worker()
    plan(random_spheres_scene(0), "force", "rgrrt", 0.05, 0)


def _remote_job(study_dict: dict[str, Any], index: int, objective: str) -> dict[str, Any]:
    """Dask entry point (plain arguments pickle across interpreters)."""
    return run_job(Study(**study_dict), index, objective)


def study_results(folder: Path) -> ResultsFile:
    """The study's record file."""
    return ResultsFile(folder / RESULTS, RECORD_FORMAT)


def _describe(record: dict[str, Any]) -> str:
    cost = record.get("max_force")
    return (f"scene {record['scene']} {record['objective']}: "
            f"{'unsolved' if cost is None else f'{cost:.3f} mN/mm'}")


def prepare(study: Study, folder: Path, resume: bool) -> list[tuple[int, str]]:
    """Create or reopen the study folder; the jobs still to run."""
    check_study(study)
    jobs.open_folder(folder / STUDY, study.to_dict(), resume, "study")
    done = {(r["scene"], r["objective"]) for r in study_results(folder).read(repair=True)}
    return [j for j in study.jobs() if j not in done]


def load_study(folder: Path) -> tuple[Study, list[dict[str, Any]]]:
    """The study definition and its finished records."""
    spec = folder / STUDY
    if not spec.exists():
        raise InputError(str(folder), "", f"no {STUDY} here: not a study folder")
    obj = json.loads(spec.read_text())
    if obj.get("format") != STUDY_FORMAT:
        raise InputError(str(spec), "format", f"expected {STUDY_FORMAT!r}")
    fields = {k: obj[k] for k in Study.__dataclass_fields__ if k in obj}
    fields.setdefault("refine", False)  # studies from before refinement ran without it
    return Study(**fields), study_results(folder).read()


def run_study(study: Study, folder: Path, *, resume: bool = False, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True,
              on_record: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run every job not yet in the results file (:func:`needle_ompl.studies.jobs.run_jobs`);
    return all records (old and new).

    KeyboardInterrupt propagates after the workers are stopped; finished runs stay recorded.
    """
    todo = prepare(study, folder, resume)
    results = study_results(folder)
    jobs.run_jobs(results, study, todo, len(study.jobs()), run_job, _remote_job, _describe, workers=workers,
                  scheduler=scheduler, initializer=_worker_init, progress=progress, on_record=on_record)
    return results.read()
