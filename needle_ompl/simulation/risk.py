"""The risk of a plan: the distribution of its executed peak f_perp under noise (``needle-ompl
risk``, ``plan --risk-runs``).

K executions of the plan (:func:`.run.simulate`, open or closed loop) on its scene, run r with
seed SeedSequence([seed, 0, r]), exactly the seeds of ``simulate SCENE --plan PLAN --seed seed``
(scene 0), so both give the same executions. Over the K executed peaks (the bottleneck f_perp of
each executed shaft, :func:`.outcome.outcome`): median, q90, CVaR_alpha (the mean of the worst
ceil((1 - alpha) K), :func:`cvar`) with a percentile bootstrap interval (``BOOTSTRAP``
resamples, 95 %), P(damage) = the mean of P(damage | peak) (the log-normal CDF when the force
model has ``f_shear_log_sd``, else the share of runs whose peak passes ``f_shear``), P(contact)
and the target error's median and q90; beside them each run's peak and target error (run
order), the plan's own (nominal) bottleneck under the same force model, the model's shear
threshold median ``f_shear`` and the nominal P(damage | the nominal bottleneck), and the
``noise`` and controller that ran (:meth:`RiskSpec.to_dict`).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from .controller import Loop
from .needle import Uncertainty

BOOTSTRAP = 2000
"""Bootstrap resamples of the CVaR interval."""
KEYS = ("runs", "alpha", "peak_median", "peak_q90", "cvar", "cvar_ci", "p_damage", "p_contact",
        "target_error_median", "target_error_q90")
"""The statistics of a risk block (:func:`statistics`)."""
BLOCK_KEYS = (*KEYS, "peaks", "target_errors", "nominal_peak", "f_shear", "nominal_p_damage", "noise")
"""The risk block's fields (``risk --json``, a plan file's ``risk``; :func:`assess`)."""


@dataclass(frozen=True)
class RiskSpec:
    """What a risk estimate runs: noise, controller, K runs, the CVaR level and the seed."""

    u: Uncertainty
    loop: Loop
    runs: int = 200
    alpha: float = 0.9
    seed: int = 0

    def check(self) -> None:
        """One-line InputError naming the first option that cannot run."""
        self.u.check()
        if not (math.isfinite(self.alpha) and 0.0 < self.alpha < 1.0):
            raise InputError("--alpha", "", f"must lie in (0, 1), got {self.alpha}")
        if self.runs < 1:
            raise InputError("--runs", "", f"must be >= 1, got {self.runs}")

    def to_dict(self) -> dict[str, Any]:
        return execution_block(self.u, self.loop, self.seed)


def execution_block(u: Uncertainty, loop: Loop, seed: int) -> dict[str, Any]:
    """The noise and controller a set of runs ran, as a risk block's ``noise`` (and a
    simulation summary's)."""
    return {"kappa_sd": u.kappa_sd, "kappa_noise": u.kappa_noise, "phi_sd": u.phi_sd,
            "sensor_sd": u.sensor_sd, "loop": "open" if loop.open_loop else "closed",
            "correction": "local" if loop.local else "tree", "replan_every": loop.replan_every,
            "replan_time": loop.replan_time, "estimator": loop.estimator, "seed": seed}


def cvar(values: np.ndarray, level: float = 0.9) -> float:
    """Mean of the worst (largest) ceil((1 - level) n) of n values, at least one (the product
    rounded to 1e-9 first: 1 - 0.95 is 0.05000000000000004 in floating point)."""
    v = np.sort(values)[::-1]
    return float(v[: max(1, math.ceil(round((1.0 - level) * v.size, 9)))].mean())


def run_seed(seed: int, run: int) -> int:
    """Run ``run``'s seed (that of scene 0 of a simulation with this seed)."""
    return int(np.random.SeedSequence([seed, 0, run]).generate_state(1)[0])


@functools.lru_cache(maxsize=2)
def _problem(scene_file: str, cost: str, params_file: str | None):
    from ..problem import NeedleProblem

    return NeedleProblem(scene_with_params(scene_file, params_file), cost)


def scene_with_params(scene_file: str, params_file: str | None):
    """The scene, with its force model replaced by ``params_file``'s (same kappa_max)."""
    import dataclasses

    from .. import params as params_mod
    from .. import scene as scene_mod

    scene = scene_mod.load(scene_file)
    if params_file is None:
        return scene
    model = params_mod.load(params_file)
    if abs(model.kappa_max - scene.needle.kappa_max) > 1e-9 * scene.needle.kappa_max:
        raise InputError(params_file, "kappa_max", f"{model.kappa_max:g} differs from the scene's "
                         f"needle kappa_max {scene.needle.kappa_max:g}")
    return dataclasses.replace(scene, force_model=model)


@functools.lru_cache(maxsize=2)
def _plan(segments: str, kappa_max: float):
    """The plan parsed once per process (its runs then share the replanner's initial tree)."""
    from ..path import from_dict

    return from_dict(json.loads(segments), "plan", kappa_max)


def execute(scene_file: str, params_file: str | None, segments: dict[str, Any], spec: RiskSpec,
            run: int) -> dict[str, Any]:
    """One execution: its peak f_perp, target error and contact (runs in a worker)."""
    from .outcome import outcome
    from .run import simulate

    problem = _problem(scene_file, "force", params_file)
    plan = _plan(json.dumps(segments), problem.scene.needle.kappa_max)
    ex = simulate(problem, plan, spec.u, spec.loop, run_seed(spec.seed, run))
    _, m = outcome(problem, ex.path, shear=False)
    return {"run": run, "peak": m["peak_force"], "error": m["target_error"], "contact": m["contact"]}


def statistics(peaks: np.ndarray, errors: np.ndarray, contacts: np.ndarray, alpha: float, params,
               seed: int) -> dict[str, Any]:
    """The risk block (module docstring) of K executions."""
    peaks = np.asarray(peaks, float)
    rng = np.random.default_rng(seed)
    boot = [cvar(peaks[rng.integers(0, peaks.size, peaks.size)], alpha) for _ in range(BOOTSTRAP)]
    damage = None if params.f_shear is None else float(np.mean([params.p_damage(float(p)) for p in peaks]))
    return {
        "runs": int(peaks.size), "alpha": alpha,
        "peak_median": float(np.median(peaks)), "peak_q90": float(np.quantile(peaks, 0.9)),
        "cvar": cvar(peaks, alpha),
        "cvar_ci": [float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))],
        "p_damage": damage, "p_contact": float(np.mean(contacts)),
        "target_error_median": float(np.median(errors)), "target_error_q90": float(np.quantile(errors, 0.9)),
    }


def assess(scene_file: str, plan: dict[str, Any], spec: RiskSpec, params_file: str | None = None,
           workers: int = 1) -> dict[str, Any]:
    """The risk block of ``plan`` (a plan or path object) on ``scene_file`` under ``spec``,
    its K executions in ``workers`` processes (1: in this one). The first runs here, building
    the problem and loading the compiled code; the others run in processes forked from this
    one, which start with both."""
    from multiprocessing import get_context

    from ..studies.jobs import quiet_worker

    spec.check()
    scene = _problem(scene_file, "force", params_file).scene
    segments = {"start": plan.get("start"), "segments": plan.get("segments")}
    jobs = [(scene_file, params_file, segments, spec, r) for r in range(spec.runs)]
    out = [execute(*jobs[0])]
    if workers <= 1 or len(jobs) == 1:
        out += [execute(*job) for job in jobs[1:]]
    else:
        with get_context("fork").Pool(workers, initializer=quiet_worker) as pool:
            out += pool.starmap(execute, jobs[1:], chunksize=max(1, len(jobs) // (8 * workers)))
    peaks, errors = [o["peak"] for o in out], [o["error"] for o in out]
    block = statistics(np.array(peaks), np.array(errors), np.array([o["contact"] for o in out]), spec.alpha,
                       scene.force_model, spec.seed)
    nominal, model = nominal_peak(scene_file, params_file, segments), scene.force_model
    block.update({"peaks": peaks, "target_errors": errors, "nominal_peak": nominal, "f_shear": model.f_shear,
                  "nominal_p_damage": model.p_damage(nominal), "noise": spec.to_dict()})
    return block


def nominal_peak(scene_file: str, params_file: str | None, segments: dict[str, Any]) -> float:
    """The plan's own bottleneck f_perp (mN/mm) under the force model the executions use."""
    from .outcome import outcome

    problem = _problem(scene_file, "force", params_file)
    plan = _plan(json.dumps(segments), problem.scene.needle.kappa_max)
    return float(outcome(problem, plan, shear=False)[1]["peak_force"])
