"""Heterogeneous tissue: plans in a segmented two-layer phantom carry the tissue they cross, and
their cost matches an independent integration of dn/ds = -mu(s) (f_c(s) + kappa n) with the
tissue looked up at every point."""

from __future__ import annotations

import json
from pathlib import Path

import clirun
import numpy as np
import pytest
import yaml

from needle_ompl import force, params
from needle_ompl import scene as scene_mod
from needle_ompl.anatomy.label_map import write_nifti
from needle_ompl.driver.planning import plan, plan_to_dict
from needle_ompl.path import from_dict

LAYERS = {1: (0.05, 0.05, 10.0), 2: (0.5, 0.6, 120.0)}  # label: (mu_rot, mu_norot, f_c)
SPLIT_Z = 60.0


@pytest.fixture(scope="module")
def layered_scene(tmp_path_factory) -> Path:
    """Two tissue layers (z < 60 mm, z >= 60 mm) and a ball (label 3) to steer around."""
    folder = tmp_path_factory.mktemp("layers")
    shape = (60, 60, 100)
    affine = np.diag([1.0, 1.0, 1.5, 1.0])
    affine[:3, 3] = [-30.0, -30.0, -10.0]
    idx = np.indices(shape).reshape(3, -1).T
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    labels = np.where(world[:, 2] < SPLIT_Z, 1, 2)
    labels[np.linalg.norm(world - [2.0, 0.0, 55.0], axis=1) <= 6.0] = 3
    write_nifti(folder / "layers.nii.gz", labels.reshape(shape).astype(np.int16), affine)
    scene = {
        "needle": {"kappa_max": 0.02, "diameter": 1.0, "clearance": 1.0, "max_length": 200.0},
        "insertion": {"position": [0.0, 0.0, 0.0]},
        "target": {"position": [6.0, 2.0, 110.0], "direction": [0.1, 0.03, 1.0]},
        "obstacles": [{"type": "segmentation", "image": "layers.nii.gz", "labels": [3]}],
        "tissue": [{"labels": [1], "mu_rot": LAYERS[1][0], "mu_norot": LAYERS[1][1], "f_c": LAYERS[1][2]},
                   {"labels": [2], "mu_rot": LAYERS[2][0], "mu_norot": LAYERS[2][1], "f_c": LAYERS[2][2]}],
        "force_model": "shear-double",
        "bounds": {"low": [-29.0, -29.0, -5.0], "high": [29.0, 29.0, 135.0]},
    }
    path = folder / "scene.yaml"
    path.write_text(yaml.safe_dump(scene))
    return path


def _tissue_at(points: np.ndarray, model: params.ForceParams) -> np.ndarray:
    """(mu_rot, mu_norot, f_c) per point from the analytic layers (the ball is never entered)."""
    out = np.empty((len(points), 3))
    lower = points[:, 2] < SPLIT_Z
    out[lower] = LAYERS[1]
    out[~lower] = LAYERS[2]
    return out


def _shape_peak(s, kappa, tis, depth, F_p, mu_col, h) -> float:
    """Max kappa n over the shape with its tip at ``depth``: RK4 from n(depth) = F_p to the base."""
    i_tip = int(round(depth / h))
    n = F_p
    peak = 0.0
    for i in range(i_tip, 0, -1):
        # backward in s: dn/du = mu (f_c + kappa n), u = depth - s; coefficients of step [s-h, s]
        j = i - 1
        mu, fc, k = tis[j, mu_col], tis[j, 2], kappa[j]

        def g(nn, mu=mu, fc=fc, k=k):
            return mu * (fc + k * nn)

        k1 = g(n)
        k2 = g(n + h / 2 * k1)
        k3 = g(n + h / 2 * k2)
        k4 = g(n + h * k3)
        n = n + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        peak = max(peak, k * n)
    return peak


def independent_cost(plan_dict: dict, model: params.ForceParams, h: float = 0.1) -> float:
    """Bottleneck over intermediate shapes, tissue per point, the double model's rule by tip type."""
    path = from_dict({**plan_dict, "segments": [{k: v for k, v in sg.items() if k in
                                                 ("length", "curvature", "bend_angle")}
                                                for sg in plan_dict["segments"]]}, "plan")
    total = path.total_length
    m = int(round(total / h))
    h = total / m
    s_mid = (np.arange(m) + 0.5) * h
    bounds = path.boundaries
    seg = np.clip(np.searchsorted(bounds, s_mid, side="right") - 1, 0, path.n_segments - 1)
    kappa = path.curvature[seg]
    cl = path.sample(h / 4)
    pts = np.array([cl.points[np.argmin(np.abs(cl.s - s))] for s in s_mid])
    tis = _tissue_at(pts, model)
    depths = sorted(set(np.round(bounds[1:] / h).astype(int).tolist()) | set(range(10, m, 40)))
    best = 0.0
    kmax = model.kappa_max
    for d in depths:
        k_tip = kappa[min(d, m) - 1]
        if k_tip <= 0.9 * kmax:
            best = max(best, _shape_peak(s_mid, kappa, tis, d * h, model.F_p_rot, 0, h))
        if k_tip >= 0.1 * kmax:
            best = max(best, _shape_peak(s_mid, kappa, tis, d * h, model.F_p_norot, 1, h))
    return best


@pytest.mark.parametrize("planner", ["rgrrt", "ompl-rrt"])
@pytest.mark.slow
def test_plan_cost_uses_the_tissue_it_crosses(layered_scene, planner):
    scene = scene_mod.load(layered_scene)
    result = plan(scene, "force", planner, 2.0 if planner == "rgrrt" else 6.0, seed=3)
    assert result.solved
    body = plan_to_dict(result)
    segs = body["segments"]
    assert all({"mu_rot", "mu_norot", "f_c"} <= set(sg) for sg in segs)
    # both layers are crossed and the cut sits at the layer boundary (within a tissue piece)
    crossed = {(sg["mu_rot"], sg["f_c"]) for sg in segs}
    assert crossed == {(LAYERS[1][0], LAYERS[1][2]), (LAYERS[2][0], LAYERS[2][2])}
    model = scene.force_model
    expected = independent_cost(body, model)
    assert body["max_force"] == pytest.approx(expected, rel=0.02)
    # and tissue matters: the same path in the model's uniform tissue costs clearly differently
    k = np.array([sg["curvature"] for sg in segs])
    ell = np.array([sg["length"] for sg in segs])
    uniform = force.bottleneck_cost(k, ell, model)
    assert abs(uniform - body["max_force"]) > 0.1 * body["max_force"]
    # the trace's final entry is that cost too
    assert result.trace[-1].max_force == pytest.approx(body["max_force"], rel=1e-9)


def test_force_command_reads_per_segment_tissue(layered_scene, tmp_path):
    scene = scene_mod.load(layered_scene)
    result = plan(scene, "force", "rgrrt", 1.0, seed=1)
    body = plan_to_dict(result)
    out = tmp_path / "plan.json"
    out.write_text(json.dumps(body))
    r = clirun.run("force", out, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["cost"] == pytest.approx(body["max_force"], rel=1e-12)
    # a path that names tissue on only some segments is rejected, naming the segment
    body["segments"][0].pop("f_c")
    out.write_text(json.dumps(body))
    r = clirun.run("force", out)
    assert r.returncode == 2 and "segments[0]" in r.stderr
