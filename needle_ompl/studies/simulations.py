"""Closed-loop (or open-loop) insertions of many runs: plans, records, summary; resumable.

A simulation (:class:`Simulation`) executes, on each of its scenes (a scene file, or ``envs``
random sphere scenes of the paper's protocol with seeds ``seed + i``), the scene's initial plan
``runs`` times under the given uncertainty. Files in the output folder:

- ``simulation.json``: the definition; ``--resume`` refuses a folder made by another one;
- ``plans/scene_<i>.json``: the initial plan of scene i (a plan file, planned once in the parent
  with seed ``seed + i`` for ``time`` s, or the ``--plan`` file), reused on resume, so every run
  of a scene executes the same plan and a resumed simulation continues the same experiment. A
  plan already there is executed as it is: copying another simulation's ``plans/`` into a new
  folder runs the same plans another way (open loop, other noise);
- ``results.jsonl``: one record per finished run (:class:`needle_ompl.studies.jobs.ResultsFile`);
- ``summary.json``: :func:`summarise` of the records (rewritten at the end, also after Ctrl-C).

Run r of scene i draws its needle, sensor and replanner noise from seed
SeedSequence([seed, i, r]): the open and the closed loop of one (seed, scene, run) meet the same
needle and the same sensor noise.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..path import write_json_atomic
from ..simulation import defaults
from ..simulation.risk import cvar, execution_block
from .jobs import ResultsFile, open_folder, quiet_worker, run_jobs

SIMULATION = "simulation.json"
RESULTS = "results.jsonl"
SUMMARY = "summary.json"
PLANS = "plans"
DEFINITION_FORMAT = "needle-ompl/simulation"
RECORD_FORMAT = "needle-ompl/simulation-run"
SUMMARY_FORMAT = "needle-ompl/simulation-summary"
SPHERES = "spheres"
"""The scene name of the random sphere generator."""
CORRECTIONS = ("tree", "local")
"""How the closed loop corrects (:class:`needle_ompl.simulation.controller.Loop`): the tree, or
locally first."""


@dataclass(frozen=True)
class Simulation:
    """What a simulation runs (module docstring); lengths mm, angles rad, times s. The noise and
    controller default to :mod:`needle_ompl.simulation.defaults`, as the commands' options do."""

    scene: str
    runs: int
    time: float
    envs: int = 1
    cost: str = "force"
    seed: int = 0
    kappa_sd: float = defaults.NOISE["kappa_sd"]
    kappa_noise: float = defaults.NOISE["kappa_noise"]
    phi_sd: float = defaults.NOISE["phi_sd"]
    sensor_sd: float = defaults.NOISE["sensor_sd"]
    replan_every: float = defaults.REPLAN_EVERY[defaults.CORRECTION]
    replan_time: float = defaults.REPLAN_TIME
    open_loop: bool = defaults.LOOP == "open"
    protocol: dict[str, Any] | None = None
    plan: str | None = None
    correction: str = defaults.CORRECTION
    estimator: str | None = None
    """The controller's estimator (:class:`needle_ompl.simulation.controller.Loop`; None: its
    default)."""

    def to_dict(self) -> dict[str, Any]:
        return {"format": DEFINITION_FORMAT, "version": 1, **asdict(self)}

    def uncertainty(self):
        from ..simulation.needle import Uncertainty

        return Uncertainty(self.kappa_sd, self.kappa_noise, self.phi_sd, self.sensor_sd)

    def loop(self):
        from ..simulation.controller import Loop

        return Loop(self.replan_every, self.replan_time, self.open_loop, self.correction == "local",
                    self.estimator)

    def noise(self) -> dict[str, Any]:
        """The noise and controller run, as a risk block's ``noise``
        (:func:`needle_ompl.simulation.risk.execution_block`)."""
        return execution_block(self.uncertainty(), self.loop(), self.seed)

    def jobs(self) -> list[tuple[int, int]]:
        return [(i, r) for i in range(self.envs) for r in range(self.runs)]


def check(sim: Simulation) -> None:
    """One-line InputError naming the first option that cannot run."""
    from ..problem import OBJECTIVES

    if sim.correction not in CORRECTIONS:
        raise InputError("--correction", "", f"must be one of {', '.join(CORRECTIONS)}, "
                         f"got {sim.correction!r}")
    from ..simulation.controller import ESTIMATORS

    if sim.estimator is not None and sim.estimator not in ESTIMATORS:
        raise InputError("--estimator", "", f"must be one of {', '.join(ESTIMATORS)}, got {sim.estimator!r}")
    if sim.cost not in (*OBJECTIVES, "risk"):
        raise InputError("--cost", "", f"must be one of {', '.join(OBJECTIVES)}, risk, got {sim.cost!r}")
    for flag, value in (("--runs", sim.runs), ("--envs", sim.envs)):
        if value < 1:
            raise InputError(flag, "", f"must be >= 1, got {value}")
    for flag, value in (("--time", sim.time), ("--replan-every", sim.replan_every),
                        ("--replan-time", sim.replan_time)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(flag, "", f"must be a positive number, got {value}")
    sim.uncertainty().check()
    if sim.scene != SPHERES:
        if not Path(sim.scene).is_file():
            raise InputError(sim.scene, "", "scene file not found")
        if sim.envs != 1:
            raise InputError("--envs", "", "only the sphere generator has several scenes")
    elif sim.plan is not None:
        raise InputError("--plan", "", "a plan file goes with a scene file, not the sphere generator")
    if sim.plan is not None:
        check_plan(sim)


def check_plan(sim: Simulation) -> None:
    """The ``--plan`` file is a plan with a solution, valid for the scene and made on it."""
    from ..path import check_plan_scene, from_dict, read_solved_plan

    body = read_solved_plan(sim.plan)
    scene = scene_of(sim, 0)
    from_dict(body, sim.plan, scene.needle.kappa_max)
    check_plan_scene(body, sim.plan, scene.insertion, scene.target, sim.scene)


def scene_of(sim: Simulation, index: int):
    """Scene ``index`` of the simulation."""
    from .experiments import scene_at

    return scene_at(None if sim.scene == SPHERES else sim.scene, sim.seed, index, sim.protocol)


@functools.lru_cache(maxsize=4)
def _problem(sim: Simulation, index: int):
    from ..problem import NeedleProblem

    return NeedleProblem(scene_of(sim, index), "force" if sim.cost == "risk" else sim.cost)


def plan_file(folder: Path, index: int) -> Path:
    return folder / PLANS / f"scene_{index}.json"


def make_plans(sim: Simulation, folder: Path) -> None:
    """The initial plan of every scene not yet planned (the parent's work, before the runs)."""
    from ..driver.planning import plan, plan_to_dict
    from ..path import from_dict, read_json

    (folder / PLANS).mkdir(exist_ok=True)
    for i in range(sim.envs):
        out = plan_file(folder, i)
        if out.exists():
            continue
        scene = scene_of(sim, i)
        if sim.plan is not None:
            body = read_json(sim.plan)
            from_dict(body, sim.plan, scene.needle.kappa_max)  # a malformed plan fails here, naming its field
        else:
            if sim.cost == "risk":
                from ..simulation.risk_plan import plan_for_risk

                result = plan_for_risk(scene, "rgrrt", sim.time, sim.seed + i, u=sim.uncertainty())
            else:
                result = plan(scene, sim.cost, "rgrrt", sim.time, sim.seed + i)
            body = plan_to_dict(result)
            if body.get("interrupted"):
                raise KeyboardInterrupt
        write_json_atomic(out, body)


@functools.lru_cache(maxsize=8)
def _plan(path: str, kappa_max: float):
    from ..path import from_dict, read_json

    body = read_json(path)
    return (from_dict(body, path, kappa_max) if body.get("segments") else None), body.get("max_force")


def run_seed(sim: Simulation, index: int, run: int) -> int:
    return seed_of(sim.seed, index, run)


def seed_of(seed: int, index: int, run: int) -> int:
    """The generator seed of run ``run`` of scene ``index`` of a simulation seeded ``seed``."""
    return int(np.random.SeedSequence([seed, index, run]).generate_state(1)[0])


def run_job(sim: Simulation, folder: str, index: int, run: int) -> dict[str, Any]:
    """Execute run ``run`` of scene ``index`` and return its record (runs in a worker)."""
    from ..simulation.run import simulate

    scene = scene_of(sim, index)
    path, planned_cost = _plan(str(plan_file(Path(folder), index)), scene.needle.kappa_max)
    seed = run_seed(sim, index, run)
    if path is None:
        return base_record(sim, scene, index, run, seed, False, planned_cost)
    problem = _problem(sim, index)
    t0 = time.perf_counter()
    ex = simulate(problem, path, sim.uncertainty(), sim.loop(), seed)
    return execution_record(sim, problem, index, run, seed, planned_cost, ex, time.perf_counter() - t0)


def base_record(sim: Simulation, scene, index: int, run: int, seed: int, planned: bool,
                planned_cost: float | None) -> dict[str, Any]:
    return {"format": RECORD_FORMAT, "version": 1, "scene": index, "scene_name": scene.name,
            "run": run, "seed": seed, "objective": sim.cost,
            "loop": "open" if sim.open_loop else "closed", "planned": planned,
            "plan_max_force": planned_cost, "f_shear": scene.force_model.f_shear,
            "plan_p_damage": None if planned_cost is None else scene.force_model.p_damage(planned_cost)}


def execution_record(sim: Simulation, problem, index: int, run: int, seed: int, planned_cost: float | None,
                     ex, wall_time: float) -> dict[str, Any]:
    """The record of one execution (:class:`needle_ompl.simulation.run.Execution`): the executed
    shaft ended where the controller stopped it, its measurements and the replans."""
    from ..simulation.outcome import outcome

    rec = base_record(sim, problem.scene, index, run, seed, True, planned_cost)
    executed, measured = outcome(problem, ex.path)
    body = (executed if problem.tissue is None else problem.tissue.split(executed)).to_dict()
    stop = executed.total_length
    replans = [r for r in ex.replans if r.depth <= stop + 1e-9]
    outcomes = {k: sum(r.outcome == k for r in replans) for k in ("new", "corrected", "kept", "on plan")}
    rec.update({
        "kappa_factor": ex.factor, "true_kappa_max": ex.true_kappa_max, "factor_estimate": ex.factor_estimate,
        "start": body["start"], "segments": body["segments"],
        "points": np.round(executed.sample(0.5).points, 4).tolist(),
        **measured,
        "replans": len(replans), "replan_times": [r.time for r in replans],
        "replan_outcomes": outcomes, "wall_time": wall_time, "stopped": ex.stopped,
    })
    return rec


def _remote_job(sim_dict: dict[str, Any], folder: str, index: int, run: int) -> dict[str, Any]:
    return run_job(Simulation(**sim_dict), folder, index, run)


def _worker_init() -> None:
    """A quiet worker (:func:`needle_ompl.studies.jobs.quiet_worker`) with the compiled kernels loaded
    by simulating once."""
    from ..driver.planning import plan
    from ..problem import NeedleProblem
    from ..scenes.random_spheres import random_spheres_scene
    from ..simulation.controller import Loop
    from ..simulation.needle import Uncertainty
    from ..simulation.run import simulate

    quiet_worker()
    scene = random_spheres_scene(0)
    path = plan(scene, "force", "rgrrt", 0.05, 0).path
    if path is not None:
        simulate(NeedleProblem(scene, "force"), path, Uncertainty(0.1, 0.0, 0.0, 0.1), Loop(), 0)


def prepare(sim: Simulation, folder: Path, resume: bool) -> list[tuple[int, int]]:
    """Create or reopen the folder, plan the scenes; the (scene, run) jobs still to run."""
    check(sim)
    open_folder(folder / SIMULATION, sim.to_dict(), resume, "simulation")
    make_plans(sim, folder)
    done = {(r["scene"], r["run"]) for r in results_file(folder).read(repair=True)}
    return [j for j in sim.jobs() if j not in done]


def results_file(folder: Path) -> ResultsFile:
    return ResultsFile(folder / RESULTS, RECORD_FORMAT)


def load_simulation(folder: Path) -> tuple[Simulation, list[dict[str, Any]]]:
    """The definition and the finished records of a simulation folder."""
    from ..path import read_json

    spec = folder / SIMULATION
    if not spec.exists():
        raise InputError(str(folder), "", f"no {SIMULATION} here: not a simulation folder")
    obj = read_json(spec)
    if obj.get("format") != DEFINITION_FORMAT:
        raise InputError(str(spec), "format", f"expected {DEFINITION_FORMAT!r}")
    names = {f.name for f in fields(Simulation)}
    obj.setdefault("correction", "local" if obj.get("cost") == "risk" else "tree")  # what older files ran
    return Simulation(**{k: v for k, v in obj.items() if k in names}), results_file(folder).read()


def _describe(rec: dict[str, Any]) -> str:
    if not rec.get("planned"):
        return f"scene {rec['scene']} run {rec['run']}: no initial plan"
    return (f"scene {rec['scene']} run {rec['run']}: target error {rec['target_error']:.3f} mm, "
            f"peak f_perp {rec['peak_force']:.3f} mN/mm")


def run_simulation(sim: Simulation, folder: Path, *, resume: bool = False, workers: int | None = None,
                   scheduler: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Run every missing job (:func:`needle_ompl.studies.jobs.run_jobs`), then write and return
    the summary. KeyboardInterrupt propagates after the workers stop; finished runs stay recorded
    and summarised."""
    jobs = prepare(sim, folder, resume)
    results = results_file(folder)
    total = len(sim.jobs())
    try:
        run_jobs(results, sim, [(str(folder), i, r) for i, r in jobs], total, run_job, _remote_job, _describe,
                 workers=workers, scheduler=scheduler, initializer=_worker_init, progress=progress)
    finally:
        records = results.read()
        summary = summarise(records, total)
        summary["noise"] = sim.noise()
        summary["simulation"] = sim.to_dict()
        write_json_atomic(folder / SUMMARY, summary)
    return summary


def above_shear(records: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """The scenes whose executed plan's own bottleneck (``plan_max_force``) passes the shear
    threshold median ``f_shear``, each ``{scene, plan_max_force, f_shear, plan_p_damage}``
    (scene order); None without ``f_shear``."""
    if not records or records[0]["f_shear"] is None:
        return None
    first = {}
    for r in records:
        first.setdefault(r["scene"], r)
    return [{"scene": i, "plan_max_force": r["plan_max_force"], "f_shear": r["f_shear"],
             "plan_p_damage": r.get("plan_p_damage")}
            for i, r in sorted(first.items()) if r["plan_max_force"] > r["f_shear"]]


def summarise(records: list[dict[str, Any]], total: int) -> dict[str, Any]:
    """The summary of a simulation's records (module docstring of :mod:`.simulations`)."""
    done = [r for r in records if r.get("planned")]
    out: dict[str, Any] = {"format": SUMMARY_FORMAT, "version": 1, "runs": len(done),
                           "unplanned": len(records) - len(done), "complete": len(records) == total,
                           "plans_above_shear": above_shear(done)}
    if not done:
        return out
    err = np.array([r["target_error"] for r in done])
    peak = np.array([r["peak_force"] for r in done])
    angles = [r["target_angle"] for r in done if r["target_angle"] is not None]
    sheared = [r["shear_depth"] is not None for r in done]
    times = np.concatenate([np.asarray(r["replan_times"], float) for r in done])
    per_run = [float(np.median(1.0 / np.asarray(r["replan_times"]))) for r in done if r["replan_times"]]
    out.update({
        "target_error": {"median": float(np.median(err)), "q90": float(np.quantile(err, 0.9)),
                         "max": float(err.max())},
        "target_angle": None if not angles else {"median": float(np.median(angles)),
                                                 "q90": float(np.quantile(angles, 0.9))},
        "collisions": {"margin": sum(r["margin"] for r in done), "contact": sum(r["contact"] for r in done)},
        "peak_force": {"median": float(np.median(peak)), "q90": float(np.quantile(peak, 0.9)),
                       "cvar90": cvar(peak)},
        "insertion_force": {"median": float(np.median([r["insertion_force"] for r in done]))},
        "sheared": None if done[0]["f_shear"] is None else float(np.mean(sheared)),
        "replan_hz": None if times.size == 0 else {
            "median": float(np.median(1.0 / times)), "min": float((1.0 / times).min()),
            "run_median_min": float(min(per_run))},
        "replans_kept": int(sum(r["replan_outcomes"]["kept"] for r in done)),
        "replans": int(sum(r["replans"] for r in done)),
    })
    return out
