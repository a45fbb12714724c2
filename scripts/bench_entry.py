"""Benchmark: entry search on the skin against a grid of fixed entry points.

    .venv/bin/python scripts/bench_entry.py [--out out/bench_entry] [--scenes chest_ct,lung,ct_sized]
        [--search-time 10] [--seeds 3] [--grid-time 1] [--grid-spacing 10] [--workers 2]

Scenes, each with its target and arrival direction as today, the needle entering anywhere on
the skin within 0.35 rad of the inward normal, ribs excluded (obstacles), through
``scene from-segmentation ... --entry skin``:

- ``chest_ct``: the chest CT of ``scene chest-ct``, the body from slicerio's CT by HU threshold
  (``--ct CTChest4.nrrd``);
- ``lung``: the shipped lung phantom, the body the union of its structures;
- ``ct_sized``: the CT-sized (512 x 512 x 400, 0.7 x 0.7 x 1 mm, oblique) resampled chest
  segmentation of ``scripts/bench_anatomy.py`` (its target and arrival direction, insertion ->
  target), the body the union of its structures.

``--study RUNS`` also reruns the README's chest-CT study (``experiment scene``, force against
length planner, RUNS seeds of 10 s, one worker) on the shipped chest-CT scene with its insertion
patch replaced by the skin (the body from the CT) and its arrival direction freed:
``OUT/chest_ct_study/``; ``results.json`` adds the length ratio over all pairs (the study's own
ratios leave out the scenes whose force plan is straight: they have no force ratio).

Measured per scene: the scene build (``scene from-segmentation`` as a process under
``/usr/bin/time``: wall time and peak memory, the skin surface included); the entry search
(``plan --time SEARCH --seed s``, s = 0..SEEDS-1: cost, first solution, peak memory); the grid
(the brute force a user would otherwise script): the admissible skin points thinned to one per
GRID-mm cube (the one nearest the cube's centre), each planned as a point insertion (position,
the inward normal as its cone axis, max_angle 0.35; the bounds a point-insertion scene gets:
the box of insertion and target with a margin, within the image) for GRID_TIME s with seed 0, in WORKERS
processes. Grid points the needle cannot reach are still planned (a brute force does not
know). The grid's time is the sum of its plans' budgets. Results: ``OUT/<scene>/grid.jsonl``
(one line per point; rerunning continues), ``OUT/results.json`` and a table on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

CLI = str(Path(sys.executable).with_name("needle-ompl"))
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
MAX_ANGLE = 0.35
OBSTACLES = "cervical vertebral column,thoracic vertebral column,lumbar vertebral column,vessels"


def timed(args: list[str], cwd: Path) -> dict:
    """Run the CLI under /usr/bin/time -v: wall s, peak MB, stdout."""
    r = subprocess.run(["/usr/bin/time", "-v", CLI, *args], cwd=cwd, env=ENV, text=True, capture_output=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{r.stderr}")
    rss = float(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1)) / 1024
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", r.stderr).group(1)
    secs = sum(float(x) * 60**i for i, x in enumerate(reversed(wall.split(":"))))
    return {"wall": secs, "peak_mb": rss, "stdout": r.stdout}


def scene_inputs(name: str, out: Path) -> list[str]:
    """The ``scene from-segmentation`` arguments of a benchmark scene."""
    import yaml

    if name == "chest_ct":
        import slicerio

        from needle_ompl.scenes.chest_ct import materialise

        scene = materialise(out / "chest_ct_files")
        obj = yaml.safe_load(scene.read_text())
        t = obj["target"]
        return [str(scene.parent / "chest_ct.seg.nrrd"), "--obstacle-labels", OBSTACLES,
                "--target", ",".join(map(str, t["position"])), "--target-direction",
                ",".join(map(str, t["direction"])),
                "--ct", str(Path(slicerio.__file__).parent / "data" / "CTChest4.nrrd"),
                "--tissue-labels", "tissue:0.24:47.7,right lung+left lung:0.155:20"]
    if name == "lung":
        folder = ROOT / "scenes" / "lung_phantom"
        obj = yaml.safe_load((folder / "scene.yaml").read_text())
        t = obj["target"]
        return [str(folder / "lung_phantom.nii.gz"),
                "--label-names", str(folder / "lung_phantom_labels.json"),
                "--obstacle-labels", "airway,artery,vein,mediastinum",
                "--target", ",".join(map(str, t["position"])), "--target-direction",
                ",".join(map(str, t["direction"])),
                "--tissue-labels", "body_wall:0.24:47.7,lung:0.155:20,tumour:0.31:80"]
    if name == "ct_sized":
        import bench_anatomy

        data = bench_anatomy.make_inputs()
        direction = np.subtract(data["target"], data["insertion"])
        return [data["image"], "--obstacle-labels", "2,3,4", "--target", ",".join(map(str, data["target"])),
                "--target-direction", ",".join(f"{v:.4f}" for v in direction),
                "--tissue-labels", bench_anatomy.TISSUE,
                "--needle-from", str(bench_anatomy.OUT / "needle.yaml")]
    raise SystemExit(f"unknown scene {name!r}")


def grid_points(scene, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Admissible skin points thinned to one per ``spacing``-mm cube, and their normals."""
    pts = scene.skin.points
    cell = np.floor(pts / spacing).astype(np.int64)
    centre = (cell + 0.5) * spacing
    off = np.linalg.norm(pts - centre, axis=1)
    order = np.lexsort((off, cell[:, 2], cell[:, 1], cell[:, 0]))
    keep = np.ones(order.size, bool)
    keep[1:] = np.any(cell[order][1:] != cell[order][:-1], axis=1)
    chosen = order[keep]
    return pts[chosen], np.array([scene.skin.smooth_normal(p) for p in pts[chosen]])


def _plan_point(args) -> dict:
    """One grid point as a point insertion (forked worker)."""
    from needle_ompl.driver.planning import plan, plan_to_dict
    from needle_ompl.scene import default_bounds

    i, p, n, budget = args
    low, high = default_bounds(p, _SCENE.target)  # as from-segmentation --insertion writes them
    s = dataclasses.replace(_SCENE, skin=None, insertion=p, insertion_tolerance=0.5, insertion_direction=n,
                            insertion_max_angle=MAX_ANGLE, bounds_low=np.maximum(low, _SCENE.bounds_low),
                            bounds_high=np.minimum(high, _SCENE.bounds_high))
    r = plan(s, "force", "rgrrt", budget, 0)
    cost = plan_to_dict(r)["max_force"] if r.solved else None
    return {"i": i, "point": p.tolist(), "cost": cost}


_SCENE = None


def run_grid(scene, folder: Path, spacing: float, budget: float, workers: int) -> dict:
    global _SCENE
    from multiprocessing import get_context

    pts, nrm = grid_points(scene, spacing)
    log = folder / "grid.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            done[rec["i"]] = rec
    todo = [(i, pts[i], nrm[i], budget) for i in range(len(pts)) if i not in done]
    _SCENE = scene
    t0 = time.perf_counter()
    with open(log, "a") as f, get_context("fork").Pool(workers) as pool:
        for k, rec in enumerate(pool.imap_unordered(_plan_point, todo), 1):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            done[rec["i"]] = rec
            if k % 50 == 0:
                print(f"  grid {len(done)}/{len(pts)}", flush=True)
    costs = [r["cost"] for r in done.values() if r["cost"] is not None]
    best = min(done.values(), key=lambda r: np.inf if r["cost"] is None else r["cost"])
    return {"points": len(pts), "solved": len(costs), "best": None if not costs else min(costs),
            "best_point": best["point"], "plan_seconds": len(pts) * budget,
            "wall_this_run": time.perf_counter() - t0}


def chest_study(out: Path, runs: int, budget: float) -> dict:
    """The chest-CT study with skin entry and a free arrival direction (module docstring)."""
    import slicerio
    import yaml

    from needle_ompl.scenes.chest_ct import materialise

    shipped = materialise(out / "chest_ct_files")
    obj = yaml.safe_load(shipped.read_text())
    obj["insertion"] = {"region": "skin", "tolerance": 0.5, "max_angle": MAX_ANGLE,
                        "body": {"ct": str(Path(slicerio.__file__).parent / "data" / "CTChest4.nrrd")}}
    obj["target"].pop("direction")
    obj.pop("bounds")
    obj["name"] = "chest-ct-skin-free"
    scene = shipped.parent / "skin_free.yaml"
    scene.write_text(yaml.safe_dump(obj, sort_keys=False))
    folder = out / "chest_ct_study"
    cmd = ["experiment", "scene", str(scene), "--runs", str(runs), "--time", str(budget), "--seed", "0",
           "--workers", "1", "--out", str(folder)]
    if folder.exists():
        cmd.append("--resume")
    subprocess.run([CLI, *cmd], check=True, env=ENV)
    summary = json.loads((folder / "summary.json").read_text())
    by: dict[int, dict[str, dict]] = {}
    for line in (folder / "results.jsonl").read_text().splitlines():
        rec = json.loads(line)
        by.setdefault(rec["scene"], {})[rec["objective"]] = rec
    both = [(r["force"], r["length"]) for r in by.values()
            if r.get("force", {}).get("solved") and r.get("length", {}).get("solved")]
    lr = np.array([f["length"] / g["length"] for f, g in both])
    peaks = np.array([[f["max_force"], g["max_force"]] for f, g in both])
    summary["all_pairs"] = {  # the length ratio also where the force plan is straight (no force ratio)
        "pairs": len(both), "length_ratio_median": float(np.median(lr)),
        "length_ratio_q25_q75": np.percentile(lr, [25, 75]).tolist(), "length_ratio_mean": float(lr.mean()),
        "length_ratio_sd": float(lr.std()), "force_peak_median": float(np.median(peaks[:, 0])),
        "length_peak_median": float(np.median(peaks[:, 1])),
        "length_peak_q75": float(np.percentile(peaks[:, 1], 75)),
        "length_plans_pressing": int((peaks[:, 1] > 0).sum()),
        "force_plan_length_median": float(np.median([f["length"] for f, _ in both]))}
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_entry"))
    ap.add_argument("--scenes", default="chest_ct,lung,ct_sized")
    ap.add_argument("--search-time", type=float, default=10.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--grid-time", type=float, default=1.0)
    ap.add_argument("--grid-spacing", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-grid", action="store_true", help="skip the grid (scene build and search only)")
    ap.add_argument("--study", type=int, default=0, metavar="RUNS",
                    help="also rerun the chest-CT study with skin entry and a free arrival (RUNS seeds)")
    args = ap.parse_args()
    out = Path(args.out)
    results = {}
    from needle_ompl import scene as scene_mod

    if args.study:
        results["chest_ct_study"] = chest_study(out, args.study, 10.0)
        (out / "results.json").write_text(json.dumps(results, indent=1))
    for name in [n for n in args.scenes.split(",") if n]:
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        scene_file = folder / "skin.yaml"
        build = timed(["scene", "from-segmentation", *scene_inputs(name, out), "--entry", "skin",
                       "--entry-max-angle", str(MAX_ANGLE), "--out", str(scene_file)], folder)
        rebuild = timed(["scene", "from-segmentation", *scene_inputs(name, out), "--entry", "skin",
                         "--entry-max-angle", str(MAX_ANGLE), "--out", str(scene_file)], folder)
        search = []
        for seed in range(args.seeds):
            plan_file = folder / f"search_{seed}.json"
            run = timed(["plan", str(scene_file), "--time", str(args.search_time), "--seed", str(seed),
                         "--out", str(plan_file)], folder)
            body = json.loads(plan_file.read_text())
            search.append({"seed": seed, "cost": body["max_force"], "peak_mb": run["peak_mb"],
                           "first_solution": body["stats"]["first_solution_time"],
                           "load_time": body["stats"]["load_time"], "entry": body["entry"]})
        row = {"build": {k: build[k] for k in ("wall", "peak_mb")},
               "build_cached": {k: rebuild[k] for k in ("wall", "peak_mb")}, "search": search}
        scene = scene_mod.load(scene_file)
        row["admissible_points"] = int(scene.skin.points.shape[0])
        if not args.no_grid:
            row["grid"] = run_grid(scene, folder, args.grid_spacing, args.grid_time, args.workers)
        results[name] = row
        (out / "results.json").write_text(json.dumps(results, indent=1))
    print("| scene | scene build s (cached) / peak MB | first solution s | entry search 10 s cost "
          "(median of seeds) | grid best | search / grid | grid points x 1 s = s | grid / search time |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in results.items():
        if name == "chest_ct_study":
            continue
        costs = [s["cost"] for s in row["search"]]
        first = max(s["first_solution"] for s in row["search"])
        g = row.get("grid")
        med = float(np.median(costs))
        grid_txt = "-" if g is None else f"{g['best']:.3f}"
        ratio = "-" if g is None or not g["best"] else f"{med / g['best']:.3f}"
        gtime = "-" if g is None else f"{g['points']} x {args.grid_time:g} = {g['plan_seconds']:.0f}"
        speed = "-" if g is None else f"{g['plan_seconds'] / args.search_time:.0f}x"
        print(f"| {name} | {row['build']['wall']:.2f} ({row['build_cached']['wall']:.2f}) / "
              f"{max(row['build']['peak_mb'], max(s['peak_mb'] for s in row['search'])):.0f} | {first:.3f} | "
              f"{med:.3f} ({', '.join(f'{c:.3f}' for c in costs)}) | {grid_txt} | {ratio} | {gtime} | "
              f"{speed} |")


if __name__ == "__main__":
    main()
