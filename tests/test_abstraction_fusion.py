"""Descriptor fusion: voxel downsampling, voxel-count heuristic, IDW interpolation, view back-projection."""

from __future__ import annotations

import numpy as np

from refiner.abstraction.fusion import (
    fuse_point_features,
    interpolate_to_vertices,
    occupied_voxels,
    sample_view_poses,
    views_to_point_features,
    voxel_downsample,
    voxel_size_for_count,
)


def _sphere_points(n, r, rng):
    p = rng.normal(size=(n, 3))
    return r * p / np.linalg.norm(p, axis=1, keepdims=True)


def field(p):
    """A smooth known feature field on space (metres -> 3 values)."""
    return np.stack([np.sin(8 * p[:, 0]), np.cos(6 * p[:, 1]), 4 * p[:, 2]], axis=1)


def test_voxel_downsample_averages_within_cells():
    pts = np.array([[0.0, 0, 0], [0.04, 0.04, 0.0], [0.15, 0, 0]])
    feats = np.array([[1.0], [3.0], [10.0]])
    cen, f = voxel_downsample(pts, feats, 0.1)
    order = np.argsort(cen[:, 0])
    assert np.allclose(cen[order], [[0.02, 0.02, 0], [0.15, 0, 0]])
    assert np.allclose(f[order, 0], [2.0, 10.0])


def test_voxel_count_is_near_target_for_different_sizes():
    rng = np.random.default_rng(0)
    for r in (0.03, 0.12):
        pts = _sphere_points(60000, r, rng)
        size = voxel_size_for_count(pts, 2000)
        assert 1800 <= occupied_voxels(pts, size) <= 2200


def test_idw_reproduces_exact_voxel_feature_and_averages_between():
    vox = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    f = np.array([[0.0], [1.0]])
    out = interpolate_to_vertices(vox, f, np.array([[0.0, 0, 0], [0.5, 0, 0], [0.25, 0, 0]]), k=2)
    assert np.allclose(out[:, 0], [0.0, 0.5, 0.25], atol=1e-6)


def test_fusion_reproduces_known_feature_field_on_a_mesh():
    rng = np.random.default_rng(1)
    samples = _sphere_points(80000, 0.05, rng)
    vertices = _sphere_points(1500, 0.05, rng)
    fused, info = fuse_point_features(samples, field(samples), vertices, num_voxels=3000)
    assert abs(info["voxels"] - 3000) < 300
    err = np.abs(fused - field(vertices))
    assert err.max() < 0.05 and err.mean() < 0.01


def test_views_backproject_to_object_frame():
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    T = sample_view_poses(np.random.default_rng(2), 1, distance_range_m=(0.4, 0.5))[0]
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert 0.4 <= np.linalg.norm(T[:3, 3]) <= 0.5
    assert abs(T[0, 3]) < 1e-9 and abs(T[1, 3]) < 1e-9  # origin on the optical axis
    # a fronto-parallel plane at depth z: pixels back-project onto points whose camera z is z
    depth = np.full((24, 32), 0.5, np.float32)
    inst = np.ones((24, 32), np.int32)
    desc = np.arange(3 * 24 * 32, dtype=np.float32).reshape(3, 24, 32)
    p_obj, f = views_to_point_features(depth, inst, desc, K, T)
    p_cam = p_obj @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(p_cam[:, 2], 0.5)
    assert p_obj.shape == (768, 3) and np.array_equal(f[:, 0], desc[0].ravel())


def test_fuse_object_recovers_a_field_seen_through_stub_views():
    """End to end with a stub renderer (a sphere ray-cast) and a 'network' that reads the true field."""
    from types import SimpleNamespace

    from refiner.abstraction.fusion import fuse_object

    r = 0.05
    K = np.array([[300.0, 0, 39.5], [0, 300.0, 29.5], [0, 0, 1]])
    vs, us = np.mgrid[0:60, 0:80]
    rays = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones((60, 80))], -1)
    state = {}

    def render(meshes, T, K_, w, h, background=None):
        R, t = T[0, :3, :3], T[0, :3, 3]
        b = rays @ t
        disc = b * b - (rays * rays).sum(-1) * (t @ t - r * r)
        hit = disc > 0
        s = np.where(hit, (b - np.sqrt(np.maximum(disc, 0))) / (rays * rays).sum(-1), 0.0)
        p_obj = (rays * s[..., None] - t) @ R
        state["desc"] = np.where(hit[None], field(p_obj.reshape(-1, 3)).T.reshape(3, 60, 80), 0.0)
        return SimpleNamespace(
            color=np.zeros((h, w, 3), np.uint8), depth=s.astype(np.float32), inst=hit.astype(np.int32)
        )

    rng = np.random.default_rng(3)
    vertices = _sphere_points(500, r, rng)
    mesh = SimpleNamespace(name="sphere", vertices=vertices)
    fused, info = fuse_object(
        lambda rgb: state["desc"],
        mesh,
        K,
        80,
        60,
        rng,
        num_views=20,
        num_voxels=800,
        distance_range_m=(0.3, 0.4),
        render=render,
    )
    assert info["views"] == 20 and fused.shape == (500, 3)
    assert np.abs(fused - field(vertices)).mean() < 0.03


def test_frame_point_features_use_each_objects_label_and_pose():
    """Two planes of two classes in one annotated frame: each class gets only its own pixels, mapped into its own
    object frame (the descriptor is the object-frame point itself, so the points must equal the features)."""
    from types import SimpleNamespace

    from refiner.abstraction.fusion import frame_point_features
    from refiner.geometry import make_T

    K = np.array([[60.0, 0, 15.5], [0, 60.0, 11.5], [0, 0, 1]])
    h, w = 24, 32
    depth = np.where(np.arange(w)[None] < 16, 0.5, 0.8) * np.ones((h, 1))
    label = np.where(np.arange(w)[None] < 16, 3, 9) * np.ones((h, 1), np.int64)
    label[:2] = 0  # background rows
    T3 = make_T(np.eye(3), np.array([0.01, 0.0, 0.5]))
    c, s = np.cos(0.3), np.sin(0.3)
    T9 = make_T(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), np.array([-0.02, 0.01, 0.8]))
    vs, us = np.mgrid[0:h, 0:w]
    p_cam = np.stack([(us - K[0, 2]) / K[0, 0] * depth, (vs - K[1, 2]) / K[1, 1] * depth, depth], -1)
    desc = np.zeros((3, h, w))
    for cid, T in ((3, T3), (9, T9)):
        m = label == cid
        desc[:, m] = ((p_cam[m] - T[:3, 3]) @ T[:3, :3]).T
    objects = [
        SimpleNamespace(class_id=3, T_cam_obj=T3),
        SimpleNamespace(class_id=9, T_cam_obj=T9),
        SimpleNamespace(class_id=5, T_cam_obj=T3),
    ]  # class 5 has no pixels
    out = frame_point_features(desc, depth, label, K, objects)
    assert sorted(out) == [3, 9]
    assert len(out[3][0]) == 16 * (h - 2) and len(out[9][0]) == 16 * (h - 2)
    for cid in (3, 9):
        p, f = out[cid]
        assert np.allclose(p, f, atol=1e-9)
