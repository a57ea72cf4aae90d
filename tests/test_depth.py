"""refiner.depth: the depth residual's robust loss, its LightDR pose gradient (finite differences), occluder
rejection with a box in front, missing readings, and the hook in refine_scene (depth only, coarse-to-fine)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lightdr_scenes import RaycastRenderer, Shape, raycast

from refiner.depth import DEPTH_SCALE_M, depth_loss_and_gradient, downsample_depth, huber
from refiner.geometry import axis_angle_to_rot, make_T, rotation_angle_rad
from refiner.lightdr import apply_delta, gbuffer_pixels
from refiner.refine import REFINE_PRESETS, RefineConfig, refine_scene

torch.set_num_threads(1)

K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
W, H = 320, 240
_NOFEAT = lambda X: np.zeros(X.shape[:-1] + (1,))  # noqa: E731
NO_FEATURES = torch.zeros((0, H, W))
"""A_obs without channels: refine_scene then refines against the depth term alone."""


def _cos(a, b):
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))


def _depth_loss(shapes, T, depth_obs, **kw):
    g = raycast(shapes, T, K, W, H)
    loss, grad = depth_loss_and_gradient(g, gbuffer_pixels(g), depth_obs, T, K, weight=1.0, **kw)
    return loss, grad.double().numpy()


def test_huber_is_quadratic_then_linear_and_continuous():
    u = torch.tensor([-3.0, -1.0, -0.5, 0.0, 0.5, 1.0, 3.0])
    rho, drho = huber(u)
    assert torch.allclose(rho, torch.tensor([5.0, 1.0, 0.25, 0.0, 0.25, 1.0, 5.0]))
    assert torch.allclose(drho, torch.tensor([-2.0, -2.0, -1.0, 0.0, 1.0, 2.0, 2.0]))


@pytest.mark.slow
def test_depth_gradient_matches_finite_differences_with_occlusion():
    """A sphere in front of a tilted rectangle (partly hiding it), both off their observed poses by mm and
    a few degrees: LightDR's depth gradient (interior Jacobian + silhouette rule) against central differences
    of the loss (h = 2 mm, 0.01 rad; the FD averages the silhouettes' pixel quantisation)."""
    shapes = [Shape("sphere", 0.04, _NOFEAT), Shape("rect", (0.08, 0.06), _NOFEAT)]
    T_gt = np.stack(
        [make_T(np.eye(3), [-0.03, 0.0, 0.55]), make_T(axis_angle_to_rot([1, 0.5, 0], 0.6), [0.03, 0.01, 0.7])]
    )
    T0 = apply_delta(T_gt, np.array([[0.004, -0.003, 0.008, 0.0, 0.0, 0.0], [-0.004, 0.004, -0.01, -0.08, 0.06, 0.05]]))
    g0 = raycast(shapes, T0, K, W, H)
    assert (g0.inst == 1).sum() > 1000 and (g0.inst == 2).sum() > 3000
    depth_obs = torch.from_numpy(raycast(shapes, T_gt, K, W, H).depth)
    _, analytic = _depth_loss(shapes, T0, depth_obs)
    fd = np.zeros((2, 6))
    for o in range(2):
        for k in range(6):
            e = np.zeros((2, 6))
            e[o, k] = 0.002 if k < 3 else 0.01
            fd[o, k] = (
                _depth_loss(shapes, apply_delta(T0, e), depth_obs)[0]
                - _depth_loss(shapes, apply_delta(T0, -e), depth_obs)[0]
            ) / (2 * e[o, k])
    assert _cos(analytic[0, :3], fd[0, :3]) >= 0.9, (analytic[0], fd[0])
    assert _cos(analytic[1, :3], fd[1, :3]) >= 0.95, (analytic[1], fd[1])
    assert _cos(analytic[1, 3:], fd[1, 3:]) >= 0.95, (analytic[1], fd[1])
    # A sphere's depth image does not change with its rotation: FD exactly 0, analytic nearly so.
    assert np.abs(fd[0, 3:]).max() == 0.0
    assert np.abs(analytic[0, 3:]).max() < 0.01 * np.abs(analytic[0, :3]).max()


def _box_in_front():
    """A tilted rectangle 0.7 m away, about half of it hidden by an unmodelled box 10 cm in front."""
    target = Shape("rect", (0.08, 0.06), _NOFEAT)
    box = Shape("rect", (0.04, 0.08), _NOFEAT)
    T_gt = make_T(axis_angle_to_rot([1, 0.5, 0], 0.5), [0.0, 0.0, 0.7])
    T_box = make_T(axis_angle_to_rot([0, 1, 0], 0.2), [0.04, 0.0, 0.6])
    observed = raycast([target, box], np.stack([T_gt, T_box]), K, W, H)
    alone = raycast([target], T_gt[None], K, W, H)
    hidden = ((observed.inst == 2) & (alone.inst == 1)).sum() / (alone.inst == 1).sum()
    assert 0.3 < hidden < 0.7
    T0 = apply_delta(T_gt[None], np.array([[0.01, -0.01, 0.02, 0.05, -0.05, 0.03]]))
    return target, T_gt, T0, torch.from_numpy(observed.depth)


def test_occluder_in_front_is_rejected():
    """At the GT pose, with a box in front that the refiner does not know of: the occluder's pixels are left
    out (gradient 0 up to float32 rounding of the depths); without rejection (outlier threshold 1 m) they
    drag the pose."""
    target, T_gt, _, depth_obs = _box_in_front()
    _, grad = _depth_loss([target], T_gt[None], depth_obs)
    _, grad_all = _depth_loss([target], T_gt[None], depth_obs, outlier_m=1.0)
    assert np.abs(grad_all[0, :3]).max() > 1e4
    assert np.abs(grad).max() < 1e-4 * np.abs(grad_all).max(), (grad, grad_all)


@pytest.mark.slow
def test_refinement_with_box_in_front_converges_only_with_rejection():
    target, T_gt, T0, depth_obs = _box_in_front()
    renderer = RaycastRenderer(W, H)

    def error(cfg):
        T = refine_scene(renderer, [target], T0, K, NO_FEATURES, cfg, depth_obs=depth_obs).poses[0]
        return np.linalg.norm(T[:3, 3] - T_gt[:3, 3]), np.degrees(rotation_angle_rad(T[:3, :3], T_gt[:3, :3]))

    t0 = np.linalg.norm(T0[0, :3, 3] - T_gt[:3, 3])
    cfg = RefineConfig.preset("ray-pyramid", depth_weight=1.0, loss_pyramid=1)
    t_rej, r_rej = error(cfg)
    t_all, _ = error(RefineConfig.preset("ray-pyramid", depth_weight=1.0, loss_pyramid=1, depth_outlier_m=1.0))
    assert t0 > 0.02
    assert t_rej < 0.008 and r_rej < 1.0, (t_rej, r_rej)
    assert t_all > 0.04, t_all


@pytest.mark.slow
def test_missing_depth_is_ignored():
    """Readings of 0 (no depth) cost nothing and pull nowhere: a frame with no readings gives loss 0 and a
    zero gradient; blanking a third of the image still converges from the same init."""
    target, T_gt, T0, depth_obs = _box_in_front()
    loss, grad = _depth_loss([target], T0, torch.zeros_like(depth_obs))
    assert loss == 0.0 and np.abs(grad).max() == 0.0
    holes = depth_obs.clone()
    holes[:, : W // 3] = 0.0
    T = refine_scene(
        RaycastRenderer(W, H),
        [target],
        T0,
        K,
        NO_FEATURES,
        RefineConfig.preset("ray-pyramid", depth_weight=1.0, loss_pyramid=1),
        depth_obs=holes,
    ).poses[0]
    assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 0.01


@pytest.mark.slow
def test_depth_only_refinement_no_occluder_and_coarse_to_fine():
    """Depth only (A_obs without channels): the unoccluded tilted rectangle converges to the GT, also with a
    coarse-to-fine schedule (the depth is downsampled over its readings)."""
    target = Shape("rect", (0.08, 0.06), _NOFEAT)
    T_gt = make_T(axis_angle_to_rot([1, 0.5, 0], 0.5), [0.0, 0.0, 0.7])
    T0 = apply_delta(T_gt[None], np.array([[0.01, -0.01, 0.02, 0.05, -0.05, 0.03]]))
    depth_obs = torch.from_numpy(raycast([target], T_gt[None], K, W, H).depth)
    renderer = RaycastRenderer(W, H)
    for c2f, tol in (((), 0.001), ((2, 1), 0.003)):
        cfg = RefineConfig.preset("ray-pyramid", depth_weight=1.0, loss_pyramid=1, coarse_to_fine=c2f)
        T = refine_scene(renderer, [target], T0, K, NO_FEATURES, cfg, depth_obs=depth_obs).poses[0]
        assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < tol, c2f


def test_downsample_depth_averages_readings_only():
    d = torch.tensor([[1.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]])
    assert torch.allclose(downsample_depth(d, 2), torch.tensor([[2.0, 0.0]]))
    assert downsample_depth(d, 1) is d


def test_refine_scene_depth_argument_errors():
    target = Shape("rect", (0.08, 0.06), _NOFEAT)
    T = make_T(np.eye(3), [0, 0, 0.7])[None]
    renderer = RaycastRenderer(W, H)
    with pytest.raises(ValueError, match="needs depth_obs"):
        refine_scene(renderer, [target], T, K, NO_FEATURES, RefineConfig(depth_weight=1.0))
    with pytest.raises(ValueError, match="nothing to refine against"):
        refine_scene(renderer, [target], T, K, NO_FEATURES, RefineConfig())
    with pytest.raises(ValueError, match="depth_obs must be"):
        refine_scene(
            renderer, [target], T, K, NO_FEATURES, RefineConfig(depth_weight=1.0), depth_obs=torch.zeros(10, 10)
        )
    with pytest.raises(ValueError, match="depth_weight"):
        RefineConfig(depth_weight=-1.0)


def test_rgbd_preset_uses_the_depth_term():
    assert REFINE_PRESETS["rgbd"]["depth_weight"] > 0
    assert RefineConfig.preset("rgbd").depth_scale_m == DEPTH_SCALE_M
    assert RefineConfig.preset("paper").depth_weight == 0.0
