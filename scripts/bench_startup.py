"""What a command costs before and after its work: compiling, importing, a whole short plan.

    .venv/bin/python scripts/bench_startup.py [--baseline REV] [--repeats 5] [--ct] [--start-only]

Per code revision (this checkout, and with ``--baseline REV`` that revision installed into
``out/baseline-REV`` as ``scripts/bench_planner.py`` does), each figure in fresh processes:

- **compile, cold and warm**: ``plan`` (200 iterations, one thread), ``refine --time 0.5``,
  ``simulate --plan`` (one run) and ``risk`` (two runs) on the default scene, each first with an
  empty numba cache (``NUMBA_CACHE_DIR`` a new folder: every kernel it runs is compiled) and
  then ``--repeats`` times with that cache: "cold" is the first process's wall time, "warm" the
  later ones' median, and "compile" their difference. For ``plan`` also its reported setup.
- **warm**: ``needle-ompl warm`` on an empty cache (every kernel, on every core), this code only.
- **imports**: the interpreter start plus importing what ``plan`` imports before it reads the
  scene (the CLI, the plan command, the planning driver), median wall time and median CPU time
  (user + system).
- **plan --time 1**: the whole process on the default scene (default threads), median wall and
  median CPU time (its own and its forked trees').
- with ``--ct``: on the CT-sized segmentation of ``scripts/bench_anatomy.py`` (its inputs made
  once), ``plan --time 2`` with the field cached, the process's wall time less its search.
- with ``--start-only``: only the imports, plan --time 1 (and --ct) rows.

Revisions run one process at a time; the imports and plan rows alternate between the
revisions run by run (the host's speed drifts). The load average is recorded beside them.
Results: ``out/bench-startup/results.json`` and a table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planner import baseline_site  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "bench-startup"
SCENE = ROOT / "scenes" / "default.yaml"
IMPORTS = ("import needle_ompl.cli, needle_ompl.commands.plan_cmd, importlib.util as u\n"
           "importlib = __import__('importlib')\n"
           "importlib.import_module('needle_ompl.driver.planning' if u.find_spec('needle_ompl.driver') "
           "else 'needle_ompl.planning')\n"
           "import os; os._exit(0)")
"""What ``plan`` imports before its work, measured to the end of the imports: the process ends
with ``os._exit``, as the CLI does after flushing its files (the interpreter's teardown of numba
and LLVM, about 0.1 s, is no command's cost)."""


def timed(args: list[str], env: dict[str, str], cwd: str) -> tuple[float, subprocess.CompletedProcess]:
    return timed_cpu(args, env, cwd)[::2]


def timed_cpu(args: list[str], env: dict[str, str],
              cwd: str) -> tuple[float, float, subprocess.CompletedProcess]:
    """Wall time, CPU time (user + system of the process and every child it waited for) and
    the finished process."""
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args[2:5])} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    return wall, cpu, proc


ZERO_NOISE_TREE = ["--kappa-sd", "0", "--kappa-noise", "0", "--phi-sd", "0", "--sensor-sd", "0",
                   "--correction", "tree"]
"""The ``simulate --plan`` run these figures measure (the command's defaults before they became
the risk study's protocol), given explicitly."""


def cli(*words: str) -> list[str]:
    return [sys.executable, "-m", "needle_ompl.cli", *words]


def commands(tmp: Path, plan: Path) -> dict[str, list[str]]:
    return {
        "plan": cli("plan", str(SCENE), "--iterations", "200", "--threads", "1",
                    "--out", str(tmp / "p.json")),
        "refine": cli("refine", str(plan), "--time", "0.5", "--out", str(tmp / "r.json")),
        "simulate": cli("simulate", str(SCENE), "--plan", str(plan), "--runs", "1", "--workers", "1",
                        *ZERO_NOISE_TREE, "--out", str(tmp / "sim")),
        "risk": cli("risk", str(plan), "--runs", "2", "--workers", "1"),
    }


def compile_times(env: dict[str, str], plan: Path, repeats: int) -> dict:
    """Cold and warm wall time of each command (module docstring)."""
    out = {}
    for name in ("plan", "refine", "simulate", "risk"):
        with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as tmp:
            run_env = {**env, "NUMBA_CACHE_DIR": cache}
            walls, setups = [], []
            for _ in range(repeats + 1):
                shutil.rmtree(Path(tmp) / "sim", ignore_errors=True)
                wall, _ = timed(commands(Path(tmp), plan)[name], run_env, tmp)
                walls.append(wall)
                if name == "plan":
                    setups.append(json.loads((Path(tmp) / "p.json").read_text())["stats"]["setup_time"])
            warm = statistics.median(walls[1:])
            out[name] = {"cold": walls[0], "warm": warm, "compile": walls[0] - warm}
            if setups:
                out[name].update(setup_cold=setups[0], setup_warm=statistics.median(setups[1:]))
    return out


def warm_command(env: dict[str, str]) -> float:
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as tmp:
        return timed(cli("warm"), {**env, "NUMBA_CACHE_DIR": cache}, tmp)[0]


def imports(envs: dict[str, dict[str, str]], repeats: int) -> dict[str, dict]:
    """Median wall and CPU time of the interpreter plus plan's imports, per revision, the
    revisions alternating run by run."""
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in envs}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for name, env in envs.items():
                runs[name].append(timed_cpu([sys.executable, "-c", IMPORTS], env, tmp)[:2])
    return {name: _medians(r) for name, r in runs.items()}


def plan_process(envs: dict[str, dict[str, str]], scene: Path, seconds: float,
                 repeats: int) -> dict[str, dict]:
    """Per revision (alternating run by run): median whole-process wall and CPU time of
    ``plan --time seconds``, and the wall time outside the search. One run of each first, not
    counted (a revision whose kernels are not cached yet compiles them there)."""
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in envs}
    outside: dict[str, list[float]] = {name: [] for name in envs}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "p.json"
        for env in envs.values():
            timed(cli("plan", str(scene), "--time", str(seconds), "--out", str(out)), env, tmp)
        for _ in range(repeats):
            for name, env in envs.items():
                wall, cpu, _ = timed_cpu(cli("plan", str(scene), "--time", str(seconds), "--out", str(out)),
                                         env, tmp)
                runs[name].append((wall, cpu))
                outside[name].append(wall - json.loads(out.read_text())["stats"]["wall_time"])
    return {name: {**_medians(r), "outside": statistics.median(outside[name])} for name, r in runs.items()}


def _medians(runs: list[tuple[float, float]]) -> dict:
    return {"wall": statistics.median(w for w, _ in runs), "cpu": statistics.median(c for _, c in runs),
            "load": os.getloadavg()[0]}


def ct_scene(env: dict[str, str]) -> Path:
    """bench_anatomy's CT-sized scene (its label map made once; the scene as bench_anatomy makes
    it), its field cached by one plan."""
    import numpy as np
    from bench_anatomy import OBSTACLES, TISSUE, make_inputs
    from bench_anatomy import OUT as ANATOMY

    inputs = make_inputs()
    scene = OUT / "ct" / "scene.yaml"
    scene.parent.mkdir(parents=True, exist_ok=True)
    vec = ",".join
    direction = np.subtract(inputs["target"], inputs["insertion"])
    make = cli("scene", "from-segmentation", inputs["image"], "--obstacle-labels", vec(map(str, OBSTACLES)),
               "--tissue-labels", TISSUE, "--needle-from", str(ANATOMY / "needle.yaml"), "--out", str(scene),
               f"--insertion={vec(f'{v:.3f}' for v in inputs['insertion'])}",
               f"--target={vec(f'{v:.3f}' for v in inputs['target'])}",
               f"--target-direction={vec(f'{v:.4f}' for v in direction)}")
    with tempfile.TemporaryDirectory() as tmp:
        timed(make, env, tmp)
        timed(cli("plan", str(scene), "--time", "1", "--out", str(Path(tmp) / "p.json")), env, tmp)
    return scene


def table(results: dict) -> None:
    names = list(results)
    print("| figure | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))

    def row(label: str, get) -> None:
        cells = []
        for n in names:
            try:
                cells.append(get(results[n]))
            except KeyError:
                cells.append("-")
        print(f"| {label} | " + " | ".join(cells) + " |")

    for c in ("plan", "refine", "simulate", "risk"):
        row(f"`{c}` cold / warm process (s); compile", lambda r, c=c: "{cold:.2f} / {warm:.2f}; {compile:.2f}"
            .format(**r["compile"][c]))
    row("`plan` setup cold / warm (s)", lambda r: (
        f"{r['compile']['plan']['setup_cold']:.2f} / {r['compile']['plan']['setup_warm']:.2f}"))
    row("`warm` on an empty cache (s)", lambda r: f"{r['warm']:.1f}")
    row("interpreter + plan's imports, median wall / CPU (s)",
        lambda r: f"{r['imports']['wall']:.2f} / {r['imports']['cpu']:.2f}")
    row("`plan --time 1` process, median wall / CPU (s)",
        lambda r: f"{r['plan_1s']['wall']:.2f} / {r['plan_1s']['cpu']:.2f}")
    row("CT: cached `plan --time 2`, outside the search, median (s)", lambda r: f"{r['ct']['outside']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", metavar="REV", help="git revision to measure beside this code")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ct", action="store_true", help="also the CT-sized segmentation (makes it once)")
    ap.add_argument("--start-only", action="store_true",
                    help="only the imports and plan --time 1 rows (and --ct's): no compiling, no warm")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    base_env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR")}
    codes = {"this": base_env}
    if args.baseline:
        codes[f"baseline {args.baseline}"] = {**base_env, "PYTHONPATH": str(baseline_site(args.baseline))}
    plan = OUT / "plan.json"
    if not args.start_only:
        timed(cli("plan", str(SCENE), "--iterations", "3000", "--threads", "1", "--out", str(plan)), base_env,
              str(OUT))
    results: dict[str, dict] = {name: {} for name in codes}
    ct = ct_scene(base_env) if args.ct else None
    if not args.start_only:
        for name, env in codes.items():
            results[name]["compile"] = compile_times(env, plan, args.repeats)
        results["this"]["warm"] = warm_command(base_env)
    for key, figure in (("imports", imports(codes, args.repeats)),
                        ("plan_1s", plan_process(codes, SCENE, 1.0, args.repeats))):
        for name in codes:
            results[name][key] = figure[name]
    if ct is not None:
        for name, figure in plan_process(codes, ct, 2.0, args.repeats).items():
            results[name]["ct"] = figure
    (OUT / "results.json").write_text(json.dumps(results, indent=1))
    table(results)
    print(f"load average over the imports / plan rows: {results['this']['imports']['load']:.1f} / "
          f"{results['this']['plan_1s']['load']:.1f}")


if __name__ == "__main__":
    main()
