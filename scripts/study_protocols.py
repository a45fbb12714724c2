"""The sphere protocol's open choices, studied: one `experiment spheres` per protocol variant.

    .venv/bin/python scripts/study_protocols.py [--envs 40] [--time 10] [--variants a,b,...]
                                                [--workers 2] [--out out/protocols]

Runs ``needle-ompl experiment spheres --envs N --time T --seed 0`` for each variant (resumable:
a variant already in OUT continues with --resume), copies each ``summary.json`` to
``docs/protocols/<variant>-<T>s.json``, and prints a markdown table of the force ratio (length
planner's peak force / force planner's) with its tail next to the paper's 2.6 +- 1.9 at 100 s
("up to ten times"), and the length ratio.
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS: dict[str, list[str]] = {
    "default": [],
    "cone-0.1": ["--insertion-cone", "0.1"],
    "cone-0.3": ["--insertion-cone", "0.3"],
    "line": ["--trivial", "line"],
    "target-free-line": ["--target-direction", "free", "--trivial", "line"],
    "narrow-60": ["--width", "60"],
    "shallow-80": ["--depth", "80"],
}
"""Variant name -> its `experiment spheres` options (the default protocol first). A free arrival
direction goes with the straight trivial solution: with the arc, the straight line from the
insertion site to the target usually stays free, a plan without curvature and without force."""


def run_variant(name: str, envs: int, budget: float, workers: int, out: Path) -> Path:
    folder = out / f"{name}-{budget:g}s"
    cmd = [sys.executable, "-m", "needle_ompl.cli", "experiment", "spheres", "--envs", str(envs),
           "--time", str(budget), "--seed", "0", "--workers", str(workers), "--out", str(folder),
           *VARIANTS[name]]
    if (folder / "study.json").exists():
        cmd.append("--resume")
    subprocess.run(cmd, check=True)
    return folder


def ratios(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(force ratios, length ratios) at the end, as the study summary computes them."""
    from needle_ompl.studies.analysis import pairs, ratios_at
    from needle_ompl.studies.experiments import study_results

    fr, lr = ratios_at(pairs(study_results(folder).read()), math.inf)
    return np.array(fr), np.array(lr)


def row(name: str, folder: Path, envs: int) -> str:
    fr, lr = ratios(folder)
    if fr.size == 0:
        return f"| {name} | 0/{envs} | | | | | | |"
    q10, q50, q90 = np.quantile(fr, [0.1, 0.5, 0.9])
    return (f"| {name} | {fr.size}/{envs} | {fr.mean():.2f} +- {fr.std(ddof=1):.2f} | {q50:.2f} "
            f"({q10:.2f}-{q90:.2f}) | {fr.max():.2f} | {np.mean(fr > 3.0):.0%} | "
            f"{lr.mean():.4f} +- {lr.std(ddof=1):.4f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=40)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "protocols")
    args = ap.parse_args()
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        sys.exit(f"unknown variant(s) {unknown}; known: {', '.join(VARIANTS)}")
    docs = ROOT / "docs" / "protocols"
    docs.mkdir(parents=True, exist_ok=True)
    lines = ["| variant | solved | force ratio mean +- sd | median (q10-q90) | max | share > 3 | "
             "length ratio mean +- sd |", "|---|---|---|---|---|---|---|",
             "| the paper (100 s, 400 scenes) | 331/400 | 2.6 +- 1.9 | | about 10 | | 1.0007 +- 0.0065 |"]
    for name in names:
        folder = run_variant(name, args.envs, args.time, args.workers, args.out)
        shutil.copyfile(folder / "summary.json", docs / f"{name}-{args.time:g}s.json")
        lines.append(row(f"`{name}` ({args.time:g} s)", folder, args.envs))
        print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
