"""Real-synthetic pair sampling: seeded, orientation rule, translations in the frustum, consistent matches."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from refiner.abstraction.pairs import PairConfig, PairSampler, random_background
from refiner.geometry import make_T, rotation_angle_rad, scale_intrinsics

W, H = 64, 48
K = np.array([[80.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]])


def _ray_cast_planes(T_cam_obj, K_, width, height, half=0.08):
    """Depth, instance and object coordinates of squares z=0, |x|,|y| <= half, nearest wins."""
    vs, us = np.mgrid[0:height, 0:width]
    rays = np.stack([(us - K_[0, 2]) / K_[0, 0], (vs - K_[1, 2]) / K_[1, 1], np.ones((height, width))], -1)
    depth = np.zeros((height, width))
    inst = np.zeros((height, width), np.int32)
    xyz = np.zeros((height, width, 3))
    for i, T in enumerate(T_cam_obj):
        R, t = T[:3, :3], T[:3, 3]
        n = R[:, 2]
        denom = rays @ n
        s = np.where(np.abs(denom) > 1e-9, (n @ t) / np.where(np.abs(denom) > 1e-9, denom, 1), -1)
        p = (rays * s[..., None] - t) @ R
        hit = (np.abs(p[..., 0]) <= half) & (np.abs(p[..., 1]) <= half) & (s > 0) & ((depth == 0) | (s < depth))
        depth[hit], inst[hit], xyz[hit] = s[hit], i + 1, p[hit]
    return depth.astype(np.float32), inst, xyz


class StubRenderer:
    """Stands in for render_rgb: ray-cast planes, colour = object coordinates; records the poses."""

    def __init__(self):
        self.calls = []

    def __call__(self, meshes, T, K_, width, height, *, light, ambient, background, antialias):
        assert background.shape == (height, width, 3) and background.dtype == np.uint8
        self.calls.append(np.array(T))
        self.antialias = getattr(self, "antialias", []) + [antialias]
        depth, inst, xyz = _ray_cast_planes(T, K_, width, height)
        self.last_xyz = xyz
        color = np.where(inst[..., None] > 0, ((xyz + 0.1) * 1000).astype(np.uint8), background)
        return SimpleNamespace(color=color, depth=depth, inst=inst)


def _dataset(T_a):
    depth, inst, xyz = _ray_cast_planes(T_a, K, W, H)
    label = np.where(inst > 0, np.array([0, 3, 7])[inst], 0).astype(np.uint8)  # class ids 3 and 7
    frame = SimpleNamespace(
        color=lambda: np.zeros((H, W, 3), np.uint8),
        depth_m=lambda: depth,
        label=lambda: label,
        K=K,
        objects=[SimpleNamespace(class_id=3, T_cam_obj=T_a[0]), SimpleNamespace(class_id=7, T_cam_obj=T_a[1])],
    )
    return SimpleNamespace(frame=lambda i: frame), xyz


@pytest.fixture
def setup():
    T_a = np.stack([make_T(np.eye(3), np.array([-0.06, 0.0, 0.5])), make_T(np.eye(3), np.array([0.07, 0.01, 0.6]))])
    dataset, xyz_a = _dataset(T_a)
    stub = StubRenderer()
    cfg = PairConfig(width=W, height=H, depth_range_m=(0.4, 0.7), num_matches=400)
    sampler = PairSampler(dataset, lambda cid: f"mesh{cid}", [0], seed=5, config=cfg, render=stub)
    return sampler, stub, T_a, xyz_a, cfg


def test_pairs_are_seeded(setup):
    sampler, *_ = setup
    p1, p2, q = sampler(3), sampler(3), sampler(4)
    assert np.array_equal(p1.rgb_b, p2.rgb_b) and np.array_equal(p1.uv_a, p2.uv_a)
    assert not np.array_equal(p1.rgb_b, q.rgb_b)


def test_matches_are_the_same_object_point(setup):
    sampler, stub, T_a, xyz_a, _ = setup
    total = 0
    for index in range(6):
        pair = sampler(index)
        xyz_b = stub.last_xyz
        pa = xyz_a[pair.uv_a[:, 1], pair.uv_a[:, 0]]
        pb = xyz_b[pair.uv_b[:, 1], pair.uv_b[:, 0]]
        err = np.linalg.norm(pa - pb, axis=1)
        # pixel rounding in B: one pixel is z / f <= 0.7 / 80 = 9 mm, more on slanted planes
        assert np.all(err < 0.02) and err.mean() < 0.007
        assert np.all(pair.label_a[pair.uv_a[:, 1], pair.uv_a[:, 0]] == pair.label_b[pair.uv_b[:, 1], pair.uv_b[:, 0]])
        assert set(np.unique(pair.label_b)) <= {0, 3, 7}
        total += len(pair.uv_a)
    assert total > 100


def test_orientation_rule_and_translation_range(setup):
    sampler, stub, T_a, _, cfg = setup
    same = []
    for index in range(60):
        sampler(index)
        T_b = stub.calls[-1]
        for i in range(2):
            same.append(float(rotation_angle_rad(T_a[i, :3, :3], T_b[i, :3, :3])) < 1e-9)
        uv = T_b[:, :3, 3] @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        assert np.all((uv[:, 0] >= 0.1 * W) & (uv[:, 0] <= 0.9 * W) & (uv[:, 1] >= 0.1 * H) & (uv[:, 1] <= 0.9 * H))
        assert np.all((T_b[:, 2, 3] >= 0.4) & (T_b[:, 2, 3] <= 0.7))
    assert 0.35 < np.mean(same) < 0.65  # probability 0.5 per object


def test_resized_frames_scale_intrinsics_consistently():
    K2 = scale_intrinsics(K, 0.5, 0.5)
    # the centre of pixel (0, 0) at full resolution lies at (-0.25, -0.25) at half resolution
    p = np.array([0.0 - K[0, 2], 0.0 - K[1, 2]]) / K[0, 0]
    assert np.allclose(p * K2[0, 0] + K2[:2, 2], [-0.25, -0.25])
    bg = random_background(np.random.default_rng(0), 40, 30)
    assert bg.shape == (30, 40, 3) and bg.dtype == np.uint8 and bg.std() > 1


def test_antialias_probability_is_seeded_per_pair(setup):
    sampler, stub, _, _, cfg = setup
    import dataclasses

    sampler.config = dataclasses.replace(cfg, antialias_prob=0.5)
    for i in range(40):
        sampler(i)
    first = list(stub.antialias)
    assert 8 < sum(first) < 32  # both settings occur
    stub.antialias = []
    for i in range(40):
        sampler(i)
    assert stub.antialias == first  # a pure function of the index
    sampler.config = dataclasses.replace(cfg, antialias_prob=0.0)
    stub.antialias = []
    sampler(0)
    assert stub.antialias == [False]
