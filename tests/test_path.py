"""Arc geometry and NeedlePath against analytic geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needle_ompl import geometry
from needle_ompl.path import NeedlePath, from_dict, load, save


def test_arc_is_a_circle_of_the_right_radius_and_plane():
    kappa, phi, ell = 0.02, 0.7, 60.0
    p, T = geometry.arc_points(np.zeros(3), np.eye(3), kappa, phi, np.linspace(0, ell, 50))
    centre = np.array([math.cos(phi), math.sin(phi), 0.0]) / kappa
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=1), 1 / kappa, rtol=1e-12)
    normal = np.array([-math.sin(phi), math.cos(phi), 0.0])
    np.testing.assert_allclose(p @ normal, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(T, axis=1), 1.0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", T, p - centre), 0.0, atol=1e-9)


@pytest.mark.parametrize("k", [2, 7, 40])
def test_k_equal_pieces_compose_to_one_arc(k):
    rng = np.random.default_rng(k)
    R0 = geometry.frame_from_direction(rng.normal(size=3))
    p0 = rng.normal(size=3) * 10
    kappa, phi, ell = 0.017, -2.1, 75.0
    p1, R1 = geometry.arc_apply(p0, R0, kappa, phi, ell)
    p, R = p0, R0
    for _ in range(k):
        p, R = geometry.arc_apply(p, R, kappa, phi, ell / k)
    np.testing.assert_allclose(p, p1, atol=1e-11)
    np.testing.assert_allclose(R, R1, atol=1e-12)
    # backward arc (negative length) returns to the start
    pb, Rb = geometry.arc_apply(p1, R1, kappa, phi, -ell)
    np.testing.assert_allclose(pb, p0, atol=1e-11)
    np.testing.assert_allclose(Rb, R0, atol=1e-12)


def test_arc_to_point_reaches_the_point():
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = geometry.frame_from_direction(rng.normal(size=3))
        p = rng.normal(size=3) * 20
        q = p + rng.normal(size=3) * 50
        for backward in (False, True):
            arc = geometry.arc_to_point(p, R, q, 0.05, backward=backward)
            local_z = (R.T @ (q - p))[2] * (-1 if backward else 1)
            if arc is None:
                r = np.linalg.norm((R.T @ (q - p))[:2])
                assert local_z <= 0 or 2 * r / np.sum((q - p) ** 2) > 0.05
                continue
            kappa, phi, ell = arc
            assert 0 <= kappa <= 0.05 and ell > 0
            end, _ = geometry.arc_apply(p, R, kappa, phi, -ell if backward else ell)
            np.testing.assert_allclose(end, q, atol=1e-8)


def test_sampling_spacing_joins_and_end():
    path = NeedlePath([0.0, 0.02, 0.01], [0.0, 1.0, -2.0], [10.3, 20.0, 7.77],
                      [1.0, 2.0, 3.0], geometry.frame_from_direction([0, 1, 1]))
    c = path.sample(0.5)
    assert np.all(np.diff(c.s) <= 0.5 + 1e-12)
    assert np.all(np.linalg.norm(np.diff(c.points, axis=0), axis=1) <= 0.5 + 1e-12)
    for b in path.boundaries:
        assert np.min(np.abs(c.s - b)) < 1e-12
    end, R = path.end_pose()
    np.testing.assert_allclose(c.points[-1], end, atol=1e-12)
    np.testing.assert_allclose(c.tangents[-1], R[:, 2], atol=1e-12)
    np.testing.assert_allclose(c.points[0], [1, 2, 3])


def test_points_at_arc_lengths_are_the_sampled_points():
    path = NeedlePath([0.0, 0.02, 0.01], [0.0, 1.0, -2.0], [10.3, 20.0, 7.77],
                      [1.0, 2.0, 3.0], geometry.frame_from_direction([0, 1, 1]))
    c = path.sample(0.3)
    order = np.random.default_rng(0).permutation(c.s.size)  # any order, joins included
    np.testing.assert_allclose(path.points_at(c.s[order]), c.points[order], atol=1e-12)
    np.testing.assert_allclose(path.points_at(np.array([-1.0, 99.0])), c.points[[0, -1]], atol=1e-12)


def test_json_round_trip(tmp_path):
    path = NeedlePath([0.0, 0.02], [0.3, 1.0], [10.0, 20.0], [1.0, 2.0, 3.0],
                      geometry.frame_from_direction([1, 0, 1]))
    save(tmp_path / "p.json", path)
    back = load(tmp_path / "p.json")
    for name in ("curvature", "bend_angle", "length", "start_position", "start_rotation"):
        np.testing.assert_array_equal(getattr(back, name), getattr(path, name))


def test_defaults_and_direction_only_start():
    p = from_dict({"segments": [{"length": 5, "curvature": 0, "bend_angle": 0}]}, "x")
    np.testing.assert_allclose(p.end_pose()[0], [0, 0, 5])
    q = from_dict({"start": {"position": [1, 0, 0], "direction": [0, 3, 0]},
                   "segments": [{"length": 5, "curvature": 0, "bend_angle": 0}]}, "x")
    np.testing.assert_allclose(q.end_pose()[0], [1, 5, 0])
