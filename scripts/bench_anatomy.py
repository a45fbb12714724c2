"""Real anatomy at CT scale: scene import, first and later plan setup, peak memory.

    .venv/bin/python scripts/bench_anatomy.py [--baseline REV] [--repeats 3]

The label map: slicerio's chest CT segmentation (ribs, vertebral columns, lungs, tissue;
128 x 128 x 34 at 3.05 x 3.05 x 10 mm) resampled (nearest voxel) onto a CT-sized grid of
512 x 512 x 400 voxels of 0.7 x 0.7 x 1.0 mm, turned 12 deg about z and 6 deg about x (an
oblique affine), written as NIfTI in ``out/bench-anatomy/``. The scene: target at the point
deepest inside the right lung, insertion on the skin lateral to it, ribs and vertebral columns as
obstacles, chest wall and lung tissue, a 150 mm needle; the same scene file (label numbers)
for both revisions.

Each command runs as its own process under ``/usr/bin/time -v`` (wall time, peak resident
memory): ``scene from-segmentation``; ``plan --time 1`` with no field cache (cold), then
``--repeats`` times with the cache (later plans). "scene + setup" is what the plan reports as
the scene load (``stats.load_time``: image, field, tissue) plus the planner setup
(``stats.setup_time``: problem, compiled checks); "process before the search" is the process's
wall time less its search (``stats.wall_time``), which adds interpreter start and imports
(about 0.6 s for every scene, spheres too) and is the like-for-like figure against revisions
that do not report the scene load apart. ``--baseline REV`` runs the same commands with git
revision REV (installed into ``out/baseline-REV`` as ``scripts/bench_planner.py`` does) in the
same run. Results go to
``out/bench-anatomy/results.json`` and a table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planner import baseline_site  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out" / "bench-anatomy"
SHAPE = (512, 512, 400)
SPACING = (0.7, 0.7, 1.0)
OBSTACLES = [1, 2, 3, 4]  # ribs, cervical / thoracic / lumbar vertebral column
TISSUE = "7:0.25:45,5+6:0.12:15"  # chest wall (label 7), lungs (5, 6)


def chest_segmentation():
    import slicerio

    from needle_ompl.anatomy.reading import read_segmentation

    return read_segmentation(Path(slicerio.__file__).parent / "data" / "Segmentation.seg.nrrd")


def ct_grid(seg) -> np.ndarray:
    """The oblique CT-sized grid's affine, centred on the segmentation's box."""
    a, b = np.radians(12.0), np.radians(6.0)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    A = np.eye(4)
    A[:3, :3] = rz @ rx @ np.diag(SPACING)
    low, high = seg.bounds()
    A[:3, 3] = 0.5 * (low + high) - A[:3, :3] @ ((np.array(SHAPE) - 1) / 2.0)
    return A


def resample(seg, affine: np.ndarray) -> np.ndarray:
    """Nearest-voxel labels of ``seg`` (one layer) on the grid of ``affine`` (0 outside)."""
    src = np.asarray(seg.layer(0, None))
    to_src = np.linalg.inv(seg.affine) @ affine
    out = np.zeros(SHAPE, np.uint8)
    ij = np.stack(np.meshgrid(np.arange(SHAPE[0]), np.arange(SHAPE[1]), indexing="ij"), -1).reshape(-1, 2)
    plane = np.zeros(len(ij), np.uint8)
    for k in range(SHAPE[2]):
        idx = np.rint(ij @ to_src[:3, :2].T + k * to_src[:3, 2] + to_src[:3, 3]).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < np.array(src.shape)), axis=1)
        plane[:] = 0
        plane[ok] = src[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
        out[:, :, k] = plane.reshape(SHAPE[:2])
    return out


def make_inputs() -> dict:
    """The CT-sized label map, the needle file and the scene geometry (made once)."""
    from needle_ompl.anatomy.deepest import deepest_point
    from needle_ompl.anatomy.label_map import write_nifti

    OUT.mkdir(parents=True, exist_ok=True)
    image = OUT / "chest_ct_sized.nii.gz"
    info = OUT / "inputs.json"
    if image.exists() and info.exists():
        return json.loads(info.read_text())
    seg = chest_segmentation()
    (lung,) = seg.find(["right lung"], "bench", "")
    target, depth = deepest_point(seg, lung, "bench")
    labels = seg.layer(0, None)
    inv = np.linalg.inv(seg.affine)
    x = target.copy()
    while True:  # lateral (+x, the patient's right) to the first voxel outside the body
        idx = np.rint(inv[:3, :3] @ (x + [1.0, 0, 0]) + inv[:3, 3]).astype(int)
        if np.any(idx < 0) or np.any(idx >= seg.shape) or labels[tuple(idx)] == 0:
            break
        x = x + [1.0, 0, 0]
    A = ct_grid(seg)
    t0 = time.perf_counter()
    write_nifti(image, resample(seg, A), A)
    print(f"wrote {image} ({image.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t0:.0f} s")
    (OUT / "needle.yaml").write_text(
        "insertion: {position: [0, 0, 0]}\ntarget: {position: [0, 0, 10]}\n"
        "needle: {kappa_max: 0.02, diameter: 1.0, clearance: 1.0, max_length: 150.0}\n")
    data = {"image": str(image), "target": target.tolist(), "insertion": (x - [2.0, 0, 0]).tolist(),
            "depth": depth}
    info.write_text(json.dumps(data))
    return data


def timed(cmd: list[str], env: dict[str, str], cwd: str) -> dict:
    """Wall time (s), peak RSS (MB) and exit code of one command under /usr/bin/time -v."""
    t0 = time.perf_counter()
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    if proc.returncode != 0:
        tail = [line for line in proc.stderr.splitlines() if "error" in line.lower()][:1]
        raise RuntimeError(f"{' '.join(cmd[2:5])} failed ({proc.returncode}): {tail}")
    return {"wall": wall, "rss_mb": int(rss.group(1)) / 1024 if rss else float("nan")}


def run_code(name: str, env: dict[str, str], inputs: dict, repeats: int) -> dict:
    """from-segmentation, a cold plan and ``repeats`` cached plans with one code revision."""
    folder = OUT / name.replace(" ", "-")
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    scene = folder / "scene.yaml"
    vec = ",".join
    direction = np.subtract(inputs["target"], inputs["insertion"])
    cli = [sys.executable, "-m", "needle_ompl.cli"]
    make = [*cli, "scene", "from-segmentation", inputs["image"],
            "--obstacle-labels", vec(map(str, OBSTACLES)), "--tissue-labels", TISSUE,
            f"--insertion={vec(f'{v:.3f}' for v in inputs['insertion'])}",
            f"--target={vec(f'{v:.3f}' for v in inputs['target'])}",
            f"--target-direction={vec(f'{v:.4f}' for v in direction)}",
            "--needle-from", str(OUT / "needle.yaml"), "--out", str(scene)]
    with tempfile.TemporaryDirectory() as tmp:  # outside the checkout: `-m` must not import it
        result = {"from_segmentation": timed(make, env, tmp)}

        def plan(tag: str) -> dict:
            out = Path(tmp) / f"{tag}.json"
            r = timed([*cli, "plan", str(scene), "--time", "1", "--seed", "0", "--out", str(out)], env, tmp)
            stats = json.loads(out.read_text())["stats"]
            r["process_setup"] = r["wall"] - float(stats["wall_time"])
            if "load_time" in stats:  # older revisions do not report the scene load apart
                r["setup"] = float(stats["load_time"]) + float(stats["setup_time"])
            return r

        shutil.rmtree(folder / ".needle-ompl-cache", ignore_errors=True)
        result["plan_cold"] = plan("cold")
        result["plan_cached"] = [plan(f"cached{i}") for i in range(repeats)]
    return result


def table(results: dict) -> None:
    print("\n| command | " + " | ".join(results) + " |")
    print("|---|" + "---|" * len(results))

    def row(label: str, get) -> None:
        print(f"| {label} | " + " | ".join(get(r) for r in results.values()) + " |")

    row("`scene from-segmentation` wall (s)", lambda r: f"{r['from_segmentation']['wall']:.1f}")
    row("... peak memory (MB)", lambda r: f"{r['from_segmentation']['rss_mb']:.0f}")
    def setup(runs: list[dict], key: str) -> str:
        values = [x[key] for x in runs if key in x]
        return f"{statistics.median(values):.2f}" if values else "-"

    row("first `plan`, cold cache: scene + setup (s)", lambda r: setup([r["plan_cold"]], "setup"))
    row("... process before the search (s)", lambda r: setup([r["plan_cold"]], "process_setup"))
    row("... peak memory (MB)", lambda r: f"{r['plan_cold']['rss_mb']:.0f}")
    row("later `plan`, cached: scene + setup, median (s)", lambda r: setup(r["plan_cached"], "setup"))
    row("... process before the search, median (s)", lambda r: setup(r["plan_cached"], "process_setup"))
    row("... peak memory (MB)", lambda r: f"{max(x['rss_mb'] for x in r['plan_cached']):.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", metavar="REV", help="git revision to compare against")
    ap.add_argument("--repeats", type=int, default=3, help="cached plans per revision")
    args = ap.parse_args()
    inputs = make_inputs()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    codes = {"this": env}
    if args.baseline:
        codes[f"baseline {args.baseline}"] = {**env, "PYTHONPATH": str(baseline_site(args.baseline))}
    results = {}
    for name, code_env in codes.items():
        print(f"running {name} ...", flush=True)
        results[name] = run_code(name, code_env, inputs, args.repeats)
    (OUT / "results.json").write_text(json.dumps({"inputs": inputs, "results": results}, indent=1))
    table(results)


if __name__ == "__main__":
    main()
