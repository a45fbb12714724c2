"""Benchmark: the study runner's overhead against the ideal scenes x planners x T / workers.

    .venv/bin/python scripts/bench_study.py [--envs 10] [--time 10] [--workers 2]

Runs ``needle-ompl experiment spheres`` as a user would (a fresh process: interpreter start,
worker spawn and warm-up, every run, the summary and the figures) and prints its wall time, the
ideal time and the overhead in per cent.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=10)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).with_name("needle-ompl")), "experiment", "spheres",
               "--envs", str(args.envs), "--time", str(args.time), "--workers", str(args.workers),
               "--out", str(Path(tmp) / "study")]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
    ideal = args.envs * 2 * args.time / args.workers
    print(f"{args.envs} scenes x 2 planners x {args.time:g} s / {args.workers} workers: "
          f"ideal {ideal:.1f} s, wall {wall:.1f} s, overhead {100 * (wall / ideal - 1):.1f} %")


if __name__ == "__main__":
    main()
