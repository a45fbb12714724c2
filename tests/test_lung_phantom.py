"""The lung phantom: deterministic per seed, the shipped one matches its generator, it plans."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy import label_map as seg
from needle_ompl.anatomy.tissue import tissue_lookup
from needle_ompl.driver import planning
from needle_ompl.scenes import lung_phantom as lp
from needle_ompl.world.collision import world_for

SHIPPED = Path(__file__).resolve().parents[1] / "scenes" / "lung_phantom"
SHIPPED_SEED = 1


@pytest.mark.slow
def test_shipped_phantom_is_what_its_seed_generates():
    data, affine, scene = lp.lung_phantom(SHIPPED_SEED)
    image = seg.read_label_map(SHIPPED / lp.IMAGE_NAME)
    assert np.array_equal(image.data, data)
    assert np.allclose(image.affine, affine, atol=1e-4)
    assert yaml.safe_load((SHIPPED / "scene.yaml").read_text()) == scene
    assert set(np.unique(data).tolist()) == {0, *lp.LABELS.values()}
    assert (SHIPPED / lp.IMAGE_NAME).stat().st_size < 2_000_000
    tumour = np.argwhere(data == lp.LABELS["tumour"]) @ affine[:3, :3].T + affine[:3, 3]
    assert np.linalg.norm(tumour.mean(axis=0) - scene["target"]["position"]) < 0.75
    diameter = 2 * (tumour.shape[0] * np.prod(lp.SPACING) * 3 / (4 * np.pi)) ** (1 / 3)
    assert 14.0 <= diameter <= 21.0


@pytest.mark.slow
def test_shipped_phantom_plans_around_vessels():
    scene = scene_mod.load(SHIPPED / "scene.yaml")
    world = world_for(scene.obstacles)
    line = scene.insertion + np.linspace(0, 1, 400)[:, None] * (scene.target - scene.insertion)
    assert world.clearance(line).min() < scene.needle.tube_radius  # the straight line is blocked
    result = planning.plan(scene, "force", "rgrrt", 5.0, seed=0)
    assert result.solved
    pts = result.path.sample(0.5).points
    assert world.clearance(pts).min() > scene.needle.tube_radius
    lookup = tissue_lookup(scene.obstacles, scene.extra["tissue"])
    crossed = set(lookup.tissue_at(pts).tolist())
    assert {0, 1, 2} <= crossed  # body wall, lung, tumour
    labels = seg.read_label_map(SHIPPED / lp.IMAGE_NAME).labels_at(pts)
    assert not np.isin(labels, lp.OBSTACLE_LABELS).any()


@pytest.mark.slow
def test_other_seeds_differ_and_write_a_plannable_pair(tmp_path):
    path = lp.write_phantom(4, tmp_path)
    data = seg.read_label_map(tmp_path / lp.IMAGE_NAME).data
    shipped = seg.read_label_map(SHIPPED / lp.IMAGE_NAME).data
    assert not np.array_equal(data, shipped)
    scene = scene_mod.load(path)
    assert planning.plan(scene, "force", "rgrrt", 5.0, seed=1).solved
