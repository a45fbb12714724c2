"""Collision-query throughput of the segmentation worlds and planning in the lung phantom.

    .venv/bin/python scripts/bench_collision.py [--runs 100] [--time 10] [--points 1000000]
                                                [--arcs 20000] [--skip-planning] [--json OUT]

1. Spheres: random-spheres scene 0 rasterised at 1 mm (label map, non-trivial affine) and
   imported as a distance field and as fcl meshes; point clearance queries per second and
   arc checks (tube segments, planner-like arcs: length 1-10 mm, kappa 0-0.02 /mm, tube radius
   1.5 mm) per second, side by side with SphereWorld (numba) on the same spheres.
2. The shipped lung phantom (scenes/lung_phantom/): the same figures for its two worlds.
3. Planning in the phantom: ``--runs`` runs (seeds 0..runs-1), ``--time`` s each, force
   objective, rgrrt, default representation: success rate and median time to first solution.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.distance_field import DistanceFieldWorld
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.anatomy.mesh_world import MeshWorld
from needle_ompl.anatomy.obstacle import REPRESENTATIONS, SegmentationObstacle
from needle_ompl.driver import planning
from needle_ompl.geometry import frame_from_direction
from needle_ompl.scenes.random_spheres import WORKSPACE_HIGH, WORKSPACE_LOW, random_spheres_scene
from needle_ompl.world.collision import CollisionWorld, SphereWorld, world_for

ROOT = Path(__file__).resolve().parents[1]
PHANTOM = ROOT / "scenes" / "lung_phantom" / "scene.yaml"
RADIUS = 1.5


def sphere_label_map(tmp: Path) -> tuple[Path, SphereWorld]:
    """Spheres of random-spheres scene 0 as a NIfTI label map (1 mm, x flipped, offset)."""
    scene = random_spheres_scene(0)
    exact = world_for(scene.obstacles)
    low, high = WORKSPACE_LOW - 5.0, WORKSPACE_HIGH + 5.0
    shape = tuple(int(v) for v in np.ceil(high - low) + 1)
    A = np.diag([-1.0, 1.0, 1.0, 1.0])
    A[:3, 3] = [high[0], low[1], low[2]]
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    pts = idx @ A[:3, :3].T + A[:3, 3]
    lab = np.where(exact.clearance(pts) <= 0.0, 1, 0).reshape(shape)
    path = tmp / "spheres.nii.gz"
    write_nifti(path, lab, A)
    return path, exact


def worlds_of(path: Path, labels: list[int]) -> dict[str, CollisionWorld]:
    out: dict[str, CollisionWorld] = {}
    for rep in REPRESENTATIONS:
        t = time.perf_counter()
        out[rep] = SegmentationObstacle(path.name, path, labels, rep, cache_dir=path.parent).world()
        print(f"  built {rep} in {time.perf_counter() - t:.2f} s", flush=True)
    return out


def arcs(n: int, low: np.ndarray, high: np.ndarray, seed: int = 0) -> list[tuple]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(low, high), frame_from_direction(rng.normal(size=3)),
             rng.uniform(0.0, 0.02), rng.uniform(0.0, 2 * np.pi), -rng.uniform(1.0, 10.0))
            for _ in range(n)]


def rate(fn, count: int) -> float:
    t = time.perf_counter()
    fn()
    return count / (time.perf_counter() - t)


def measure(worlds: dict[str, CollisionWorld], low, high, n_points: int, n_arcs: int) -> dict[str, dict]:
    rng = np.random.default_rng(1)
    pts = rng.uniform(low, high, (n_points, 3))
    test = arcs(n_arcs, low, high)
    out = {}
    for name, w in worlds.items():
        slow = isinstance(w, MeshWorld)
        m = n_points // 100 if slow else n_points
        k = n_arcs // 10 if slow else n_arcs
        w.clearance(pts[:10])
        w.arc_free(*test[0], RADIUS)
        p_rate = rate(lambda w=w, m=m: w.clearance(pts[:m]), m)
        a_rate = rate(lambda w=w, k=k: [w.arc_free(*a, RADIUS) for a in test[:k]], k)
        free = np.mean([w.arc_free(*a, RADIUS) for a in test[:k]])
        out[name] = {"points_per_s": p_rate, "arcs_per_s": a_rate, "free_fraction": float(free)}
    return out


def agreement(worlds: dict[str, CollisionWorld], exact: CollisionWorld, low, high, n: int = 2000) -> dict:
    test = arcs(n, low, high, seed=5)
    want = np.array([exact.arc_free(*a, RADIUS) for a in test])
    return {name: float(np.mean([w.arc_free(*a, RADIUS) for a in test] == want))
            for name, w in worlds.items()}


def planning_study(runs: int, budget: float) -> dict:
    scene = scene_mod.load(PHANTOM)
    firsts, solved = [], 0
    for seed in range(runs):
        r = planning.plan(scene, "force", "rgrrt", budget, seed=seed)
        t = r.stats.get("first_solution_time")
        if r.solved and t is not None and t <= budget:
            solved += 1
            firsts.append(float(t))
        print(f"  run {seed}: solved={r.solved} first={t}", flush=True)
    return {"runs": runs, "time_budget": budget, "success": solved / runs,
            "median_first_solution_s": statistics.median(firsts) if firsts else None,
            "max_first_solution_s": max(firsts) if firsts else None}


def table(title: str, figures: dict[str, dict], agree: dict | None = None) -> None:
    print(f"\n{title}")
    print(f"  {'world':<16}{'points/s':>14}{'arcs/s':>12}{'free arcs':>11}" + ("  agree" if agree else ""))
    for name, f in figures.items():
        extra = f"  {agree[name]:.4f}" if agree and name in agree else ""
        print(f"  {name:<16}{f['points_per_s']:>14,.0f}{f['arcs_per_s']:>12,.0f}{f['free_fraction']:>11.3f}"
              + extra)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--arcs", type=int, default=20_000)
    ap.add_argument("--skip-planning", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    import tempfile

    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        print("spheres (random-spheres 0, 1 mm label map):")
        path, exact = sphere_label_map(Path(tmp))
        worlds: dict[str, CollisionWorld] = {"spheres (exact)": exact, **worlds_of(path, [1])}
        low, high = WORKSPACE_LOW, WORKSPACE_HIGH
        result["spheres"] = measure(worlds, low, high, args.points, args.arcs)
        result["spheres_agreement"] = agreement({k: v for k, v in worlds.items() if k != "spheres (exact)"},
                                                exact, low, high)
    print("lung phantom:")
    scene = scene_mod.load(PHANTOM)
    ob = scene.obstacles[0]
    pw = worlds_of(ob.path, [s.value for s in ob.structures])
    result["phantom"] = measure(pw, scene.bounds_low, scene.bounds_high, args.points, args.arcs)
    table("spheres: SphereWorld vs segmentation worlds on the same spheres", result["spheres"],
          result["spheres_agreement"])
    table("lung phantom (scenes/lung_phantom)", result["phantom"])
    if isinstance(pw["distance_field"], DistanceFieldWorld) and isinstance(pw["mesh"], MeshWorld):
        speed = result["phantom"]["distance_field"]["arcs_per_s"] / result["phantom"]["mesh"]["arcs_per_s"]
        print(f"  distance field / mesh arc checks: {speed:.1f}x")
    if not args.skip_planning:
        print(f"\nplanning in the phantom: {args.runs} runs x {args.time:g} s (force, rgrrt, distance field)")
        result["planning"] = planning_study(args.runs, args.time)
        p = result["planning"]
        print(f"  success {100 * p['success']:.1f} %, median first solution "
              f"{p['median_first_solution_s']:.4f} s, max {p['max_first_solution_s']:.4f} s")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
