"""Benchmark: ``steer`` on a live OpenIGTLink link against ``simulate``, on loopback.

    .venv/bin/python scripts/bench_steer.py [--out out/bench_steer] [--scenes 20] [--runs 10]
        [--free-scenes 5] [--free-runs 4] [--fault-scenes 5] [--fault-runs 10] [--long-minutes 10]
        [--only transport,lockstep,free,faults,long]

Noise of ``scripts/bench_risk.py`` (``--kappa-sd 0.15 --kappa-noise 0.1 --phi-sd 0.05
--sensor-sd 0.3``), the risk loop (local correction every 10 mm, counted replans). Scenes: the
paper's random sphere scenes, seeds 0.., each planned with ``plan --iterations 3000`` (those
without a plan are skipped). Sections:

- transport: a TRANSFORM handed to the socket until the peer decoded it, this link against
  pyigtl's polling reader (:mod:`bench_igtl`, the same run);
- lockstep: ``steer`` against the virtual needle in lockstep, in this process over loopback TCP,
  beside ``simulate``'s run of the same seed: the largest difference of target error, peak
  f_perp and executed segment; sense-to-command (a reading decoded until its command was
  sent) without a correction and with one (minus the correction's own time);
- free: the virtual needle free-running at 40 Hz and 5 mm/s: target error and peak medians
  against the simulated runs' bootstrap 95 % intervals of the median;
- faults: lockstep runs with 0.5 s tracking loss at 40 mm, 5 % NaN frames, a disconnect at
  60 mm, one 20 mm jump at 50 mm: holds, commands past the plan, advances during a hold,
  target error and contacts;
- long: a 40 Hz tracker for ``--long-minutes`` with the needle advancing slowly: steer's
  resident memory over time, readings superseded (older than a period, dropped and counted).

Writes ``OUT/bench.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import bench_igtl  # noqa: E402

from needle_ompl.cli import build_parser  # noqa: E402
from needle_ompl.commands.live_options import plan_and_problem  # noqa: E402
from needle_ompl.live.connection import listen  # noqa: E402
from needle_ompl.live.record import read_messages  # noqa: E402
from needle_ompl.live.steer import steer_from_args  # noqa: E402
from needle_ompl.live.virtual_needle import Faults, VirtualNeedle  # noqa: E402
from needle_ompl.simulation.controller import LOCAL_REPLAN_EVERY, Loop  # noqa: E402
from needle_ompl.simulation.needle import Uncertainty  # noqa: E402
from needle_ompl.simulation.outcome import outcome  # noqa: E402
from needle_ompl.simulation.run import simulate  # noqa: E402
from needle_ompl.studies.simulations import seed_of  # noqa: E402

NOISE = ["--kappa-sd", "0.15", "--kappa-noise", "0.1", "--phi-sd", "0.05", "--sensor-sd", "0.3"]
U = Uncertainty(0.15, 0.1, 0.05, 0.3)
LOOP = Loop(LOCAL_REPLAN_EVERY, 0.1, False, True)
CLI = str(Path(sys.executable).with_name("needle-ompl"))
FAULTS = {
    "tracking loss": Faults(drop_after=40.0, drop_for=0.5),
    "NaN frames": Faults(nan_rate=0.05),
    "disconnect": Faults(disconnect_at=60.0),
    "jump": Faults(jump_at=50.0, jump=20.0),
}


def scenes(out: Path, count: int) -> list[Path]:
    """Plan files of the first ``count`` sphere scenes that plan (made once, reused)."""
    plans, seed = [], 0
    while len(plans) < count and seed < 3 * count + 10:
        scene, plan = out / "scenes" / f"spheres_{seed}.yaml", out / "plans" / f"spheres_{seed}.json"
        for f in (scene, plan):
            f.parent.mkdir(parents=True, exist_ok=True)
        if not plan.exists():
            subprocess.run(
                [CLI, "scene", "random-spheres", "--seed", str(seed), "--out", str(scene)],
                check=True,
                capture_output=True,
            )
            subprocess.run(
                [CLI, "plan", str(scene), "--iterations", "3000", "--seed", str(seed), "--out", str(plan)],
                capture_output=True,
            )
        if plan.exists() and json.loads(plan.read_text()).get("solved"):
            plans.append(plan)
        seed += 1
    return plans


def live_run(
    plan: Path,
    seed: int,
    run: int,
    *,
    lockstep: bool,
    faults: Faults | None = None,
    folder: Path,
    rate: float = 40.0,
    speed: float = 5.0,
    timeout: float = 0.25,
) -> dict:
    """steer against a virtual needle in this process: the truth, the steer outcome and record."""
    _, _, problem, path = plan_and_problem(str(plan), "force")
    link = listen(0)
    vn = VirtualNeedle.at(
        problem.scene,
        path.start_position,
        path.start_rotation,
        U,
        seed_of(seed, 0, run),
        link,
        rate=rate,
        speed=speed,
        lockstep=lockstep,
        faults=faults or Faults(),
    )
    thread = threading.Thread(target=vn.serve, kwargs={"until": time.monotonic() + 600}, daemon=True)
    thread.start()
    shutil.rmtree(folder, ignore_errors=True)
    args = build_parser("steer").parse_args(
        [
            "steer",
            str(plan),
            "--tracker",
            f"127.0.0.1:{link.port}",
            *NOISE,
            "--seed",
            str(seed),
            "--run",
            str(run),
            "--tracking-timeout",
            str(timeout),
            "--out",
            str(folder),
        ]
    )
    out, _ = steer_from_args(args)
    thread.join(30)
    link.close()
    _, m = outcome(problem, vn.needle.path())
    return {
        "state": out.state,
        "holds": out.holds,
        "rejected": sum(out.rejected.values()),
        "error": m["target_error"],
        "peak": m["peak_force"],
        "contact": m["contact"],
        "segments": np.column_stack(
            [vn.needle.path().curvature, vn.needle.path().bend_angle, vn.needle.path().length]
        ),
        "limit": min(problem.scene.needle.max_length, path.total_length + 10.0),
    }


def virtual_needle_process(plan: Path, *options: str) -> tuple[subprocess.Popen, str]:
    """A ``virtual-needle PLAN --listen 0`` process under the bench's noise, and its port."""
    vn = subprocess.Popen(
        [CLI, "virtual-needle", str(plan), "--listen", "0", *NOISE, *options],
        stdout=subprocess.PIPE,
        text=True,
    )
    return vn, vn.stdout.readline().rsplit(":", 1)[1].strip()


def free_run(plan: Path, seed: int, run: int, folder: Path) -> dict:
    """steer (in this process) against a free-running ``virtual-needle`` process, as in two
    terminals: the truth from the virtual needle's record."""
    shutil.rmtree(folder, ignore_errors=True)
    vn, port = virtual_needle_process(
        plan, "--seed", str(seed), "--run", str(run), "--out", str(folder / "truth")
    )
    args = build_parser("steer").parse_args(
        [
            "steer",
            str(plan),
            "--tracker",
            f"127.0.0.1:{port}",
            *NOISE,
            "--seed",
            str(seed),
            "--run",
            str(run),
            "--out",
            str(folder / "st"),
        ]
    )
    out, _ = steer_from_args(args)
    vn.wait(120)
    truth = json.loads((folder / "truth" / "results.jsonl").read_text().splitlines()[0])
    return {
        "state": out.state,
        "holds": out.holds,
        "error": truth["target_error"],
        "peak": truth["peak_force"],
        "contact": truth["contact"],
    }


def simulated(plan: Path, seed: int, run: int) -> dict:
    _, _, problem, path = plan_and_problem(str(plan), "force")
    ex = simulate(problem, path, U, LOOP, seed_of(seed, 0, run))
    _, m = outcome(problem, ex.path)
    return {
        "error": m["target_error"],
        "peak": m["peak_force"],
        "segments": np.column_stack([ex.path.curvature, ex.path.bend_angle, ex.path.length]),
    }


def sense_times(folder: Path) -> tuple[list[float], list[float]]:
    """Sense-to-command per step: without a correction, and with one minus the correction's time
    (a command's observation is recorded after it)."""
    plain, corrected, waiting = [], [], None
    for e in read_messages(folder):
        if e.get("event") == "command" and e.get("sense_to_command") is not None:
            waiting = e["sense_to_command"]
        elif e.get("event") == "observe" and waiting is not None:
            replan = e.get("replan")
            if replan is not None and replan["outcome"] != "on plan":
                corrected.append(waiting - replan["time"])
            else:
                plain.append(waiting)
            waiting = None
    return plain, corrected


def advanced_in_hold(folder: Path) -> int:
    """Robot reports, while a hold stands, deeper than the hold's depth plus the step under way."""
    bad, holding, depth = 0, False, 0.0
    for m in read_messages(folder):
        if m.get("dir") == "out" and m.get("device") == "NeedleCommand":
            c = json.loads(m["text"])
            holding, depth = c["hold"], c["depth"]
        elif holding and m.get("dir") == "in" and m.get("device") == "NeedleState":
            bad += json.loads(m["text"])["depth"] > depth + 0.5 + 1e-9
    return bad


def max_command(folder: Path) -> float:
    return max(
        json.loads(m["text"])["depth"]
        for m in read_messages(folder)
        if m.get("dir") == "out" and m.get("device") == "NeedleCommand"
    )


def ms(values) -> dict:
    v = np.asarray(values, float) * 1e3
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median_ms": float(np.median(v)),
        "p99_ms": float(np.percentile(v, 99)),
        "max_ms": float(v.max()),
    }


def bootstrap_median_ci(x: np.ndarray, seed: int = 0, n: int = 4000) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    meds = np.median(rng.choice(x, (n, x.size)), axis=1)
    return float(np.quantile(meds, 0.025)), float(np.quantile(meds, 0.975))


def section_lockstep(plans: list[Path], runs: int, tmp: Path) -> dict:
    diffs, plain, corrected, errors, holds = [], [], [], [], 0
    for i, plan in enumerate(plans):
        seed = int(plan.stem.split("_")[1])
        for r in range(runs):
            # a hold (no reading within the timeout, on a loaded machine) would end the equality
            live = live_run(plan, seed, r, lockstep=True, folder=tmp / "lockstep", timeout=30.0)
            holds += live["holds"]
            sim = simulated(plan, seed, r)
            seg = (
                np.abs(live["segments"] - sim["segments"]).max()
                if live["segments"].shape == sim["segments"].shape
                else math.inf
            )
            diffs.append(max(abs(live["error"] - sim["error"]), abs(live["peak"] - sim["peak"]), seg))
            errors.append(live["error"])
            a, b = sense_times(tmp / "lockstep")
            plain += a
            corrected += b
        print(f"lockstep scene {i}: max difference so far {max(diffs):.3g}", flush=True)
    return {
        "runs": len(diffs),
        "max_difference": float(max(diffs)),
        "equal_runs": int(sum(d <= 1e-6 for d in diffs)),
        "target_error_median": float(np.median(errors)),
        "sense_to_command": ms(plain),
        "sense_to_command_corrected_minus_correction": ms(corrected),
    }


def section_free(plans: list[Path], runs: int, tmp: Path) -> dict:
    live, sim = {"error": [], "peak": []}, {"error": [], "peak": []}
    plain, corrected, holds = [], [], 0
    for plan in plans:
        seed = int(plan.stem.split("_")[1])
        for r in range(runs):
            a = free_run(plan, seed, r, tmp / "free")
            holds += a["holds"]
            b = simulated(plan, seed, r)
            x, y = sense_times(tmp / "free" / "st")
            plain += x
            corrected += y
            for k in live:
                live[k].append(a[k])
                sim[k].append(b[k])
    out = {
        "runs": len(live["error"]),
        "holds": holds,
        "sense_to_command": ms(plain),
        "sense_to_command_corrected_minus_correction": ms(corrected),
    }
    for k in live:
        lv, sv = np.array(live[k]), np.array(sim[k])
        lo, hi = bootstrap_median_ci(sv)
        llo, lhi = bootstrap_median_ci(lv, 1)
        out[k] = {
            "live_median": float(np.median(lv)),
            "sim_median": float(np.median(sv)),
            "sim_ci": [lo, hi],
            "live_ci": [llo, lhi],
            "within": bool(lo <= np.median(lv) <= hi and llo <= np.median(sv) <= lhi),
            "live": lv.tolist(),
            "sim": sv.tolist(),
        }
    return out


def section_faults(plans: list[Path], runs: int, tmp: Path) -> dict:
    out = {}
    for name, faults in FAULTS.items():
        rows = []
        for plan in plans:
            seed = int(plan.stem.split("_")[1])
            for r in range(runs):
                folder = tmp / "faults"
                row = live_run(plan, seed, 100 + r, lockstep=True, faults=faults, folder=folder)
                row["past_plan"] = max_command(folder) > row["limit"] + 1e-9
                row["advanced_in_hold"] = advanced_in_hold(folder)
                rows.append(row)
        err = np.array([r["error"] for r in rows])
        out[name] = {
            "runs": len(rows),
            "done": sum(r["state"] == "done" for r in rows),
            "holds_median": float(np.median([r["holds"] for r in rows])),
            "rejected_median": float(np.median([r["rejected"] for r in rows])),
            "past_plan": sum(r["past_plan"] for r in rows),
            "advanced_in_hold": sum(r["advanced_in_hold"] for r in rows),
            "target_error_median": float(np.median(err)),
            "target_error_q90": float(np.quantile(err, 0.9)),
            "contacts": sum(r["contact"] for r in rows),
        }
        print(f"faults {name}: {out[name]}", flush=True)
    return out


def rss_kib(pid: int) -> int:
    status = Path(f"/proc/{pid}/status")
    if not status.exists():
        return 0
    for line in status.read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def section_long(plan: Path, minutes: float, tmp: Path) -> dict:
    length = sum(s["length"] for s in json.loads(plan.read_text())["segments"])
    speed = length / (minutes * 60.0)
    folder = tmp / "long"
    shutil.rmtree(folder, ignore_errors=True)
    vn, port = virtual_needle_process(plan, "--speed", f"{speed:.6g}", "--rate", "40")
    steer = subprocess.Popen(
        [
            CLI,
            "steer",
            str(plan),
            "--tracker",
            f"127.0.0.1:{port}",
            *NOISE,
            "--out",
            str(folder),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    samples, t0 = [], time.monotonic()
    while steer.poll() is None and time.monotonic() - t0 < minutes * 60 + 120:
        time.sleep(5.0)
        rss = rss_kib(steer.pid) if steer.poll() is None else 0
        if rss:
            samples.append((time.monotonic() - t0, rss))
    if steer.poll() is None:
        steer.send_signal(signal.SIGINT)
    steer.wait(60)
    vn.send_signal(signal.SIGINT)
    vn.wait(60)
    link = [e for e in read_messages(folder) if e.get("event") == "link"][0]
    rss = np.array([s[1] for s in samples], float)
    settled = rss[len(rss) // 10 :]  # after the first tenth (imports, the tree, first corrections)
    return {
        "minutes": (samples[-1][0] if samples else 0.0) / 60.0,
        "readings_received": link["received"],
        "superseded": link["superseded"],
        "overflowed": link["overflowed"],
        "rss_mib_first_last": [float(settled[0]) / 1024, float(settled[-1]) / 1024],
        "rss_growth": float(settled[-1] / settled[0] - 1.0),
        "rss_max_over_min": float(settled.max() / settled.min()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_steer"))
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--free-scenes", type=int, default=5)
    ap.add_argument("--free-runs", type=int, default=4)
    ap.add_argument("--free-offset", type=int, default=0, help="the free section's first scene (to split it)")
    ap.add_argument("--fault-scenes", type=int, default=5)
    ap.add_argument("--fault-runs", type=int, default=10)
    ap.add_argument("--long-minutes", type=float, default=10.0)
    ap.add_argument("--only", default="transport,lockstep,free,faults,long")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_file = out / "bench.json"
    results = json.loads(results_file.read_text()) if results_file.exists() else {}
    only = set(args.only.split(","))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tmp = Path(tempfile.mkdtemp(prefix="bench_steer_"))
    plans = scenes(out, max(args.scenes, args.free_offset + args.free_scenes, args.fault_scenes))
    if "transport" in only:
        matrices = bench_igtl.frames(2000, 0)
        decoded, _ = bench_igtl.bench_link(matrices, 0.002)
        results["transport"] = {"this": decoded, "pyigtl": bench_igtl.bench_pyigtl(matrices[:500], 0.002)}
    if "lockstep" in only:
        results["lockstep"] = section_lockstep(plans[: args.scenes], args.runs, tmp)
    if "free" in only:
        results["free"] = section_free(
            plans[args.free_offset : args.free_offset + args.free_scenes], args.free_runs, tmp
        )
    if "faults" in only:
        results["faults"] = section_faults(plans[: args.fault_scenes], args.fault_runs, tmp)
    if "long" in only:
        results["long"] = section_long(plans[0], args.long_minutes, tmp)
    results["load"] = os.getloadavg()
    results_file.write_text(json.dumps(results, indent=1))
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
