"""The planner's ahead-of-time twins (needle_ompl.aot) compute what numba's kernels compute.

Each twin is called beside its numba dispatcher on the arguments a real plan passes (recorded
from a plan's own calls) and must return the same bits; a plan made with the twins must be the
plan made without them; the twins' declared signatures must be the types the JIT specialises on
in real plans (fixed and free arrival, the length objective, refinement), so no call of a twin
meets a type it was not compiled for; and a twin whose source changed is not used.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from needle_ompl import aot

ROOT = Path(__file__).resolve().parents[1]

if not aot.built():
    pytest.skip("the ahead-of-time twins are not built (needle-ompl warm)", allow_module_level=True)

def jit_signatures(scene_seed: int, objective: str = "force") -> dict[str, list[list[str]]]:
    """The specialisations numba compiles for each twinned kernel in a real plan with the twins off."""
    probe = f"""
import importlib, json
from needle_ompl import aot
from needle_ompl.driver import planning
from needle_ompl.scenes.random_spheres import random_spheres_scene
from needle_ompl.planners.refine import refine
from needle_ompl.problem import NeedleProblem
scene = random_spheres_scene({scene_seed})
r = planning.plan(scene, "{objective}", "rgrrt", seed=1, iterations=3000)
if r.path is not None:
    refine(NeedleProblem(scene, "{objective}"), r.path)
print(json.dumps({{name: [[str(t) for t in s] for s in getattr(importlib.import_module(m), name).signatures]
                  for name, (m, _) in aot.KERNELS.items()}}))
"""
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "NEEDLE_OMPL_NO_AOT": "1"})
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def declared(name: str) -> list[str]:
    """The argument types of a twin's declared signature, as numba prints them."""
    from numba.core import sigutils

    args, _ = sigutils.normalize_signature(aot.KERNELS[name][1])
    return [str(t) for t in args]


def same_kind(jit: str, twin: str) -> bool:
    """A JIT argument type is served by the twin's: equal, or the twin takes any layout."""
    return jit == twin or (twin.endswith(", A)") and jit.rsplit(",", 1)[0] == twin.rsplit(",", 1)[0])


@pytest.mark.slow
@pytest.mark.parametrize(("scene_seed", "objective"), [(3, "force"), (1004, "length")])
def test_declared_signatures_are_the_types_real_plans_pass(scene_seed, objective):
    sigs = jit_signatures(scene_seed, objective)
    for name, seen in sigs.items():
        want = declared(name)
        for s in seen:
            assert len(s) == len(want) and all(same_kind(a, b) for a, b in zip(s, want, strict=True)), (
                name, s, want)


def _bits(value) -> object:
    if isinstance(value, tuple):
        return tuple(_bits(v) for v in value)
    if isinstance(value, np.ndarray):
        return (value.shape, value.tobytes())
    return float(value) if not isinstance(value, bool | np.bool_) else bool(value)


def test_every_twin_returns_its_kernels_bits():
    """The kernels on inputs of a real plan's shapes (random, seeded): the same bits."""
    import importlib

    from needle_ompl.force import UNSTARTED

    rng = np.random.default_rng(4)

    def frame():
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        return np.ascontiguousarray(q * np.sign(np.linalg.det(q)))

    n = 40
    pos = rng.normal(scale=30.0, size=(n, 3))
    rot = np.stack([frame() for _ in range(n)])
    key, depth = rng.uniform(0, 5, n), rng.uniform(0, 80, n)
    centers, radii = rng.normal(scale=20.0, size=(6, 3)), rng.uniform(2, 8, 6)
    cases = {
        "proximal_force_scalar": [(10.0, 0.01, 5.0, 0.3, 0.05), (UNSTARTED, 0.0, 2.0, 0.1, 0.2)],
        "edge_step": [(UNSTARTED, UNSTARTED, 0.0, 0.015, 4.0, 0.02, 12.0, 20.0, 0.2, 0.4, 0.05, False),
                      (10.0, 12.0, 1.5, 0.004, 4.0, 0.02, 12.0, 20.0, 0.2, 0.4, 0.05, True)],
        "nearest_reachable": [(rng.normal(scale=30.0, size=3), pos, rot, key, depth, n, 4.0, 0.02, 150.0,
                               flag, np.array([0.0, 0.0, 1.0]), -2.0) for flag in (False, True)],
        "backward_arc": [(pos[1], rot[1], 0.012, 0.7, 6.0), (pos[2], rot[2], 0.0, 0.0, 3.0)],
        "arc_clear_of_spheres": [(pos[k], rot[k], 0.01, 1.1, -20.0, 1.5, 0.5, centers, radii)
                                 for k in range(6)],
        "arc_to_point_raw": [(pos[0], rot[0], pos[3])],
        "arcs_to_point": [(pos, rot, pos[5])],
        "chain_ends": [(np.ascontiguousarray(np.column_stack(
            [rng.uniform(0, 0.02, 4), rng.uniform(-3, 3, 4), rng.uniform(1, 20, 4)])), False, pos[0],
            rot[0])],
    }
    for name, args_list in cases.items():
        kernel = getattr(importlib.import_module(aot.KERNELS[name][0]), name)
        for args in args_list:
            assert _bits(aot.twin(kernel)(*args)) == _bits(kernel(*args)), name


def test_a_plan_with_twins_is_the_plan_without():
    out = {}
    for twins in ("0", "1"):
        path = ROOT / "out" / f"aot-plan-{twins}.json"
        path.parent.mkdir(exist_ok=True)
        scene = str(ROOT / "scenes" / "default.yaml")
        r = subprocess.run([sys.executable, "-m", "needle_ompl.cli", "plan", scene, "--iterations", "4000",
                            "--threads", "1", "--out", str(path)], capture_output=True, text=True,
                           timeout=300, env={**os.environ, "NEEDLE_OMPL_NO_AOT": twins})
        assert r.returncode == 0, r.stderr
        out[twins] = json.loads(path.read_text())
    assert out["0"]["segments"] == out["1"]["segments"]
    assert out["0"]["max_force"] == out["1"]["max_force"] and out["0"]["trace"][-1]["max_force"] > 0


def test_a_twin_of_a_changed_source_or_another_numba_is_not_used(tmp_path):
    """The built module and its stamps copied to another cache folder: used as they are; not used
    once a recorded source stamp or numba's differs (as after an edit or an upgrade)."""
    import shutil

    built = next(p for p in aot.folder().glob(f"{aot.NAME}*") if p.suffix == ".so")
    recorded = json.loads((aot.folder() / aot.STAMPS).read_text())

    def used(record: dict) -> bool:
        shutil.copy(built, tmp_path / built.name)
        (tmp_path / aot.STAMPS).write_text(json.dumps(record))
        r = subprocess.run([sys.executable, "-c", "from needle_ompl import aot; print(aot.built())"],
                           capture_output=True, text=True,
                           env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
        assert r.returncode == 0, r.stderr
        return r.stdout.strip() == "True"

    assert used(recorded)
    first = next(iter(recorded["stamps"]))
    edited = {**recorded["stamps"], first: [recorded["stamps"][first][0], recorded["stamps"][first][1] + 1]}
    assert not used({**recorded, "stamps": edited})
    assert not used({**recorded, "versions": {**recorded["versions"], "numba": ["elsewhere", 0]}})
