"""refiner.loss (the image loss and its gradient at LightDR's pixels) and refiner.optim (the AdaGrad step)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from refiner.loss import observation_targets, value_and_grad
from refiner.optim import AdaGrad
from refiner.refine import RefineConfig


def _scene(H=6, W=8, D=2):
    g = torch.Generator().manual_seed(0)
    A_obs = torch.rand((D, H, W), generator=g, dtype=torch.float64)
    A_R = torch.rand((D, H, W), generator=g, dtype=torch.float64)
    inst = np.zeros((H, W), np.int32)
    inst[1:4, 2:6] = 1
    pix = torch.as_tensor(np.flatnonzero(inst.reshape(-1)))  # stand-in for the dilated pixels
    pixels = SimpleNamespace(pix=pix, obj=torch.zeros(len(pix), dtype=torch.long))
    return A_obs, A_R, inst, pixels


def test_plain_loss_is_the_masked_sum_and_its_gradient_at_the_pixels():
    A_obs, A_R, inst, pixels = _scene()
    obs = torch.zeros(inst.shape, dtype=torch.bool)
    obs[0, 0] = True  # an observed pixel outside the render
    targets = observation_targets(1, A_obs, obs)
    loss, grad_image, dl = value_and_grad(targets, inst, pixels, A_R, A_R, None, RefineConfig(), 1)
    mask = torch.as_tensor(inst > 0) | obs
    assert loss == pytest.approx(float(((A_R - A_obs) ** 2 * mask).sum()), rel=1e-12)
    assert grad_image is A_R
    flat = lambda A: A.permute(1, 2, 0).reshape(-1, A.shape[0])[pixels.pix]  # noqa: E731
    assert torch.allclose(dl, 2.0 * (flat(A_R) - flat(A_obs)))


def test_feature_weight_scales_loss_and_gradient():
    A_obs, A_R, inst, pixels = _scene()
    t = observation_targets(1, A_obs, None)
    l1, _, d1 = value_and_grad(t, inst, pixels, A_R, A_R, None, RefineConfig(), 1)
    l2, _, d2 = value_and_grad(t, inst, pixels, A_R, A_R, None, RefineConfig(feature_weight=0.5), 1)
    assert l2 == pytest.approx(0.5 * l1) and torch.allclose(d2, 0.5 * d1)


def test_coarse_targets_average_blocks_and_refuse_a_scale_that_does_not_divide():
    A_obs, *_ = _scene(H=4, W=8)
    t = observation_targets(2, A_obs, None)
    assert (t.height, t.width, t.scale) == (2, 4, 2)
    assert torch.allclose(t.A_obs_flat[0].double(), A_obs[:, :2, :2].mean(dim=(1, 2)))
    with pytest.raises(ValueError, match="does not divide"):
        observation_targets(3, A_obs, None)


def test_adagrad_first_step_moves_each_parameter_by_lr_against_the_gradient():
    T = np.stack([np.eye(4)] * 2)
    T[:, 2, 3] = 1.0
    opt = AdaGrad(RefineConfig(), np.ones(2))
    g = np.zeros((2, 6))
    g[0, 0], g[1, 2] = 3.0, -0.5
    T1 = opt.step(T, g, 0)
    assert T1[0, 0, 3] == pytest.approx(-1e-2) and T1[1, 2, 3] == pytest.approx(1.0 + 1e-2)  # |step| = lr
    assert np.allclose(opt.cache[0], [9, 0, 0, 0, 0, 0]) and np.allclose(opt.cache[1, 2], 0.25)
    T2 = opt.step(T1, np.zeros((2, 6)), 1)  # zero gradient: no motion
    assert np.allclose(T2, T1)


def test_block_adagrad_keeps_the_gradient_direction_within_translation_and_rotation():
    T = np.eye(4)[None].copy()
    T[0, 2, 3] = 1.0
    g = np.array([[3.0, 0.0, 0.3, 0.0, 0.0, 0.0]])  # z's gradient is 10x weaker than x's
    per_param = AdaGrad(RefineConfig(), np.ones(1)).step(T, g, 0)
    block = AdaGrad(RefineConfig(adagrad_state="block"), np.ones(1))
    T1 = block.step(T, g, 0)
    # per parameter, z moves as far as x (the weak gradient's noise becomes a full step); per block, 10x less
    assert per_param[0, 0, 3] == pytest.approx(-1e-2) and per_param[0, 2, 3] == pytest.approx(1.0 - 1e-2)
    norm = np.hypot(3.0, 0.3)
    assert T1[0, 0, 3] == pytest.approx(-1e-2 * 3.0 / norm) and T1[0, 2, 3] == pytest.approx(1.0 - 1e-2 * 0.3 / norm)
    assert np.allclose(T1[0, :3, :3], np.eye(3))  # no rotation gradient: no rotation
    assert np.allclose(block.cache[0], [9.09] * 3 + [0.0] * 3)
    with pytest.raises(ValueError, match="adagrad_state"):
        RefineConfig(adagrad_state="blocks")
