"""OMPL benchmark tooling: run planners through ``ompl.tools.Benchmark``, enrich, convert.

Each planner runs as Algorithm 1 (:class:`BottleneckPlanner`) around its inner planner, named
``<objective>-<planner>`` (OMPL prefixes ``control_``). OMPL 2.0.1 hands the post-run event a
copy of the run's properties, so per-run values are collected there and written back into the
recorded experiment before the log is saved. Extra ``runs`` columns: ``max_force`` (mN/mm),
``path_length`` (mm), ``first_solution_time`` (s), ``improvements``, ``iterations``,
``restarts`` and ``nodes`` (RG-RRT only). Logs convert with ``ompl_benchmark_statistics`` into
an SQLite database that Planner Arena (``plannerarena``) opens.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ompl import tools as ot
from ompl import util as ou

from .. import plugins
from ..driver.planning import seed_ompl
from ..problem import NeedleProblem
from ..scene import Scene

EXTRA_COLUMNS = {
    "max_force": "max force REAL",
    "path_length": "path length REAL",
    "first_solution_time": "first solution time REAL",
    "improvements": "improvements INTEGER",
    "iterations": "iterations INTEGER",
    "restarts": "restarts INTEGER",
    "nodes": "nodes INTEGER",
}


@dataclass(frozen=True)
class BenchmarkResult:
    log: Path
    runs: int


def _metrics(planner) -> dict[str, str]:
    best = planner.best_path
    inner_stats = getattr(planner.inner, "stats", {})
    out = {
        "max force REAL": "inf" if not planner.trace else repr(planner.trace[-1].max_force),
        "path length REAL": "inf" if best is None else repr(best.total_length),
        "first solution time REAL": "inf" if planner.first_solution_time is None
        else repr(planner.first_solution_time),
        "improvements INTEGER": str(len(planner.trace)),
    }
    for key in ("iterations", "restarts", "nodes"):
        if key in inner_stats:
            out[EXTRA_COLUMNS[key]] = str(int(inner_stats[key]))
    return out


def benchmark_scene(scene: Scene, planners: Sequence[str], runs: int, time_limit: float, log: Path,
                    objective: str = "force", seed: int = 0, epsilon: float = 1e-4) -> BenchmarkResult:
    """Benchmark ``planners`` on one scene and write an enriched OMPL log file."""
    from ..planners.bottleneck import BottleneckPlanner

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    seed_ompl(seed)
    problem = NeedleProblem(scene, objective)
    bench = ot.Benchmark(problem.ss, scene.name)
    bench.addExperimentParameter("objective", "ENUM", objective)
    bench.addExperimentParameter("epsilon", "REAL", repr(epsilon))
    bench.addExperimentParameter("kappa_max", "REAL", repr(scene.needle.kappa_max))
    bench.addExperimentParameter("obstacles", "INTEGER", str(len(scene.obstacles)))
    for name in planners:
        inner = plugins.planner_factory(name)(problem.si, problem)
        bench.addPlanner(BottleneckPlanner(problem.si, problem, inner, epsilon, name=f"{objective}-{name}"))
    collected: dict[str, list[dict[str, str]]] = {}

    def post_run(planner, run) -> None:  # noqa: ARG001 - `run` is a copy in OMPL 2.0.1
        collected.setdefault(planner.getName(), []).append(_metrics(planner))

    bench.setPostRunEvent(post_run)
    req = ot.Request(maxTime=float(time_limit), maxMem=4096.0, runCount=int(runs), displayProgress=False,
                     saveConsoleOutput=False, simplify=False)
    bench.benchmark(req)
    exp = bench.getRecordedExperimentData()
    recorded = exp.planners
    for pe in recorded:
        name = pe.name.removeprefix("control_")
        values = collected.get(name, [])
        run_list = pe.runs
        for run, extra in zip(run_list, values, strict=False):
            for key, value in extra.items():
                run[key] = value
        pe.runs = run_list
    exp.planners = recorded
    log.parent.mkdir(parents=True, exist_ok=True)
    tmp = log.with_name(f".{log.name}.tmp")
    bench.saveResultsToFile(str(tmp))
    tmp.replace(log)
    return BenchmarkResult(log, sum(len(v) for v in collected.values()))


def to_database(logs: Sequence[Path], db: Path) -> Path:
    """Convert OMPL logs into one SQLite database (``ompl_benchmark_statistics``)."""
    from ompl.tools import computeViews, readBenchmarkLog

    tmp = db.with_name(f".{db.name}.tmp")
    if tmp.exists():
        tmp.unlink()
    readBenchmarkLog(str(tmp), [str(p) for p in logs], False)
    computeViews(str(tmp), False)
    tmp.replace(db)
    return db

