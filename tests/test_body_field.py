"""The body of a skin region against independent computations: hole filling against scipy's
per-slice fill, coarsening against a loop over blocks, the ball-voxel test against every voxel,
the cropped and cached body against the whole image's skin."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from needle_ompl.anatomy import field_cache
from needle_ompl.anatomy.ball_voxels import balls_clear
from needle_ompl.anatomy.body import coarsen, depth_field, fill_axial
from needle_ompl.anatomy.body_field import open_body, skin_points


def blobs(shape: tuple[int, int, int], seed: int) -> np.ndarray:
    """A random mask of smooth blobs with holes (thresholded smoothed noise)."""
    noise = ndimage.gaussian_filter(np.random.default_rng(seed).normal(size=shape), 1.5)
    return noise > 0.02


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_holes_are_filled_slice_by_slice_as_scipy_fills_them(axis):
    mask = blobs((23, 31, 19), axis)
    perm = [(axis + 1) % 3, (axis + 2) % 3, axis]  # array axis `axis` points along world z
    A = np.zeros((4, 4))
    for world, a in enumerate(perm):
        A[world, a] = 1.0
    A[3, 3] = 1.0
    filled = fill_axial(mask, A)
    expected = np.stack([ndimage.binary_fill_holes(np.take(mask, s, axis=axis))
                         for s in range(mask.shape[axis])], axis=axis)
    assert filled.shape == mask.shape and np.array_equal(filled, expected)
    assert filled.sum() > mask.sum()  # the blobs had holes to fill


@pytest.mark.parametrize("order", ["C", "F"])
def test_coarsening_is_the_majority_of_each_block(order):
    """Blocks of 3 x 2 x 1 voxels (0.5, 0.7, 1.5 mm) of a mask whose shape is no multiple of
    the block: each block in when more than half of its 6 voxels are (missing ones out)."""
    mask = np.asarray(blobs((17, 13, 9), 7), order=order)
    labels = np.where(mask, 5, 0).astype(np.uint8)
    A = np.diag([0.5, 0.7, 1.5, 1.0])
    out, B = coarsen(labels, A)
    f = (3, 2, 1)
    expected = np.zeros((6, 7, 9), bool)
    for i, j, k in itertools.product(*(range(n) for n in expected.shape)):
        block = mask[i * 3:(i + 1) * 3, j * 2:(j + 1) * 2, k:k + 1]
        expected[i, j, k] = 2 * int(block.sum()) > 6
    assert np.array_equal(out, expected)
    assert np.allclose(np.linalg.norm(B[:3, :3], axis=0), [1.5, 1.4, 1.5])
    assert np.allclose(B[:3, 3], (np.array(f) - 1) / 2.0 * np.array([0.5, 0.7, 1.5]))


def test_a_ball_meets_a_voxel_exactly_when_its_distance_to_the_voxel_is_within_the_radius():
    """Against the distance from each point to every labelled voxel's box, on a rotated grid
    of 0.8 x 1.0 x 1.7 mm voxels."""
    rng = np.random.default_rng(3)
    data = rng.integers(0, 4, size=(9, 8, 7)).astype(np.uint8)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A = np.eye(4)
    A[:3, :3] = Q @ np.diag([0.8, 1.0, 1.7])
    A[:3, 3] = [5.0, -2.0, 1.0]
    points = (np.array([4.0, 3.5, 3.0]) + rng.uniform(-6, 6, size=(400, 3))) @ A[:3, :3].T + A[:3, 3]
    radius = 0.9
    got = balls_clear(data, A, np.array([2, 3]), points, radius)
    inv = np.linalg.inv(A)
    u = points @ inv[:3, :3].T + inv[:3, 3]
    idx = np.argwhere(np.isin(data, [2, 3]))
    for p in range(points.shape[0]):
        nearest = np.clip(u[p], idx - 0.5, idx + 0.5)
        dist = np.linalg.norm((nearest - u[p]) @ A[:3, :3].T, axis=1).min()
        assert got[p] == (dist > radius), (p, dist)
    assert 0 < got.sum() < got.size


def test_the_cropped_cached_body_has_the_whole_images_skin_within_reach(tmp_path):
    """A body that the reach crops on several sides: its skin points within max_length equal
    those of the whole mask's field, and the second open memory-maps what the first stored."""
    from needle_ompl.regions.skin import BodySource

    n = (70, 60, 50)
    x = np.indices(n).reshape(3, -1).T * 1.5 - np.array([52.0, 45.0, 37.0])
    body = ((x[:, 0] / 45.0) ** 2 + (x[:, 1] / 35.0) ** 2 <= 1.0).reshape(n)
    A = np.diag([1.5, 1.5, 1.5, 1.0])
    A[:3, 3] = [-52.0, -45.0, -37.0]

    class Source(BodySource):
        def content(self, source, obstacles=()):
            return "ellipse", tmp_path

        def mask(self, source, obstacles=(), reach=None):
            return body, A

    spec = Source(structure="body")
    target, reach = np.array([20.0, 0.0, 0.0]), 40.0
    field_cache.COUNTS.update(built=0, loaded=0)
    a = open_body(spec, "test", (), target, reach, tmp_path)
    assert a.mask.shape != body.shape  # cropped
    whole = depth_field(body, A, "test")
    pw, nw = skin_points(body, A, whole)
    keep = np.linalg.norm(pw - target, axis=1) <= reach
    mine = np.linalg.norm(a.points - target, axis=1) <= reach
    assert mine.sum() == keep.sum()
    gap, j = cKDTree(pw[keep]).query(a.points[mine])
    assert gap.max() <= 1e-4 and np.unique(j).size == j.size
    np.testing.assert_allclose(a.normals[mine], nw[keep][j], atol=1e-4)
    inside = target + np.random.default_rng(0).uniform(-reach, reach, size=(500, 3)) / np.sqrt(3)
    np.testing.assert_allclose(a.depth.clearance(inside), whole.clearance(inside), atol=1e-4)
    from needle_ompl.anatomy import body_field

    body_field._MEMORY.clear()
    b = open_body(spec, "test", (), target, reach, tmp_path)
    assert field_cache.COUNTS == {"built": 1, "loaded": 1}
    np.testing.assert_array_equal(b.points, a.points)
    np.testing.assert_array_equal(b.mask, a.mask)
