"""Correspondences between two hand-made camera views of a plane."""

from __future__ import annotations

import numpy as np
import pytest

from refiner.abstraction.correspondence import (
    backproject,
    find_correspondences,
    labels_to_instances,
    project,
)
from refiner.geometry import axis_angle_to_rot, make_T

K = np.array([[100.0, 0, 32.0], [0, 100.0, 24.0], [0, 0, 1]])
H, W = 48, 64


def _plane_view(T_cam_obj, half=0.1):
    """Depth and instance map of the square z=0, |x|,|y| <= half (object frame), by ray casting."""
    vs, us = np.mgrid[0:H, 0:W]
    rays = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones_like(us, float)], -1)
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    n = R[:, 2]
    s = (n @ t) / (rays @ n)  # ray parameter = depth
    p_obj = (rays * s[..., None] - t) @ R  # R^T (p - t)
    inside = (np.abs(p_obj[..., 0]) <= half) & (np.abs(p_obj[..., 1]) <= half) & (s > 0)
    depth = np.where(inside, s, 0.0).astype(np.float32)
    return inside.astype(np.int32), depth, p_obj.astype(np.float32)


def test_backproject_project_roundtrip():
    uv = np.array([[3.0, 4.0], [60.0, 40.0]])
    p = backproject(uv, np.array([0.5, 2.0]), K)
    uv2, z = project(p, K)
    assert np.allclose(uv2, uv) and np.allclose(z, [0.5, 2.0])


@pytest.mark.parametrize("use_gbuffer", [False, True])
def test_matches_land_on_the_same_object_point(use_gbuffer):
    T_a = make_T(np.eye(3), np.array([0.0, 0.0, 0.6]))
    T_b = make_T(axis_angle_to_rot(np.array([0.0, 1.0, 0.0]), np.array(0.3)), np.array([0.02, -0.01, 0.7]))
    inst_a, depth_a, xyz_a = _plane_view(T_a)
    inst_b, depth_b, xyz_b = _plane_view(T_b)
    kwargs = dict(xyz_obj_a=xyz_a) if use_gbuffer else dict(depth_a=depth_a)
    corr = find_correspondences(
        inst_a,
        T_a[None],
        K,
        inst_b,
        T_b[None],
        K,
        np.random.default_rng(0),
        num_samples=300,
        depth_b=depth_b,
        **kwargs,
    )
    assert len(corr) > 200
    assert (corr.object_index == 0).all()
    pa = xyz_a[corr.uv_a[:, 1], corr.uv_a[:, 0]]
    pb = xyz_b[corr.uv_b[:, 1], corr.uv_b[:, 0]]
    # rounding to the pixel grid: half a pixel at 0.7 m with f = 100 is ~4 mm, slanted a bit more
    assert np.max(np.linalg.norm(pa - pb, axis=1)) < 0.006


def test_occluded_or_outside_points_are_dropped():
    T = make_T(np.eye(3), np.array([0.0, 0.0, 0.6]))
    inst, depth, _ = _plane_view(T)
    occluder_depth = depth.copy()
    occluder_depth[:, : W // 2][depth[:, : W // 2] > 0] = 0.3  # something in front on the left half of B
    corr = find_correspondences(
        inst,
        T[None],
        K,
        inst,
        T[None],
        K,
        np.random.default_rng(1),
        num_samples=1000,
        depth_a=depth,
        depth_b=occluder_depth,
    )
    assert len(corr) > 0 and (corr.uv_b[:, 0] >= W // 2).all()
    assert np.array_equal(corr.uv_a, corr.uv_b)  # identical views: identity matches
    T_far = make_T(np.eye(3), np.array([5.0, 0.0, 0.6]))  # B's object outside the image
    corr = find_correspondences(inst, T[None], K, inst, T_far[None], K, np.random.default_rng(1), depth_a=depth)
    assert len(corr) == 0


def test_requires_exactly_one_source_of_a_coordinates():
    inst = np.zeros((2, 2), np.int32)
    with pytest.raises(ValueError):
        find_correspondences(inst, np.eye(4)[None], K, inst, np.eye(4)[None], K, np.random.default_rng(0))


def test_labels_to_instances_follows_class_order():
    label = np.array([[0, 5], [2, 7]], np.uint8)
    assert labels_to_instances(label, [2, 5]).tolist() == [[0, 2], [1, 0]]
