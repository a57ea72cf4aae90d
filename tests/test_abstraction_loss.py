"""Contrastive loss with hard-negative normalisation, background term, full training loss."""

from __future__ import annotations

import pytest
import torch

from refiner.abstraction.loss import (
    LossConfig,
    background_loss,
    descriptor_training_loss,
    match_loss,
    non_match_loss,
    sample_non_matches,
)

torch.set_num_threads(1)


def _field(h=6, w=8, d=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(d, h, w, generator=g)


def test_perfect_match_gives_zero_match_loss():
    desc = _field()
    uv = torch.tensor([[0, 0], [3, 2], [7, 5]])
    assert match_loss(desc, desc.clone(), uv, uv).item() == 0.0


def test_match_loss_is_mean_squared_distance():
    a = torch.zeros(3, 2, 2)
    b = torch.zeros(3, 2, 2)
    b[:, 0, 1] = torch.tensor([1.0, 2.0, 2.0])  # pixel (x=1, y=0): squared distance 9
    uv_a = torch.tensor([[0, 0], [0, 0]])
    uv_b = torch.tensor([[1, 0], [0, 0]])
    assert abs(match_loss(a, b, uv_a, uv_b).item() - 4.5) < 1e-6


def test_hard_negative_normalisation_counts_only_violators():
    a = torch.zeros(1, 1, 4)
    b = torch.zeros(1, 1, 4)
    b[0, 0] = torch.tensor([0.1, 0.3, 0.7, 2.0])  # distances 0.1, 0.3 violate M = 0.5; 0.7, 2.0 do not
    uv_a = torch.zeros(4, 2, dtype=torch.long)
    uv_b = torch.tensor([[0, 0], [1, 0], [2, 0], [3, 0]])
    loss, n_hard = non_match_loss(a, b, uv_a, uv_b, margin=0.5)
    assert n_hard == 2
    expected = ((0.5 - 0.1) ** 2 + (0.5 - 0.3) ** 2) / 2  # divided by H- = 2, not by 4
    assert abs(loss.item() - expected) < 1e-6
    loss0, n0 = non_match_loss(a, b, uv_a[2:], uv_b[2:], margin=0.5)
    assert n0 == 0 and loss0.item() == 0.0


def test_non_match_loss_gradient_finite_at_coincident_descriptors():
    a = torch.zeros(2, 1, 1, requires_grad=True)
    loss, n = non_match_loss(
        a, torch.zeros(2, 1, 1), torch.zeros(1, 2, dtype=torch.long), torch.zeros(1, 2, dtype=torch.long)
    )
    loss.backward()
    assert n == 1 and torch.isfinite(a.grad).all()


def test_background_loss_is_weighted_mean_over_background_only():
    desc = torch.zeros(3, 2, 2)
    desc[:, 0, 0] = torch.tensor([1.0, 1.0, 1.0])  # background, ||f||^2 = 3
    desc[:, 1, 1] = torch.tensor([10.0, 0.0, 0.0])  # foreground: must not count
    bg = torch.tensor([[True, True], [False, False]])
    assert abs(background_loss(desc, bg, weight=0.1).item() - 0.1 * 1.5) < 1e-6
    assert background_loss(desc, torch.zeros(2, 2, dtype=torch.bool)).item() == 0.0


def test_non_matches_lie_in_mask_and_away_from_true_match():
    mask = torch.zeros(20, 20, dtype=torch.bool)
    mask[5:15, 5:15] = True
    uv_a = torch.tensor([[1, 1], [2, 2]])
    uv_b = torch.tensor([[10, 10], [6, 6]])
    g = torch.Generator().manual_seed(0)
    nm_a, nm_b = sample_non_matches(uv_a, uv_b, mask, 150, g, min_distance_px=3.0)
    assert 200 < nm_a.shape[0] <= 300
    assert mask[nm_b[:, 1], nm_b[:, 0]].all()
    true_b = torch.where((nm_a == uv_a[0]).all(1)[:, None], uv_b[0], uv_b[1])
    assert ((nm_b - true_b).float().norm(dim=1) >= 3.0).all()


def test_object_scope_draws_non_matches_on_the_matchs_own_object():
    label = torch.zeros(20, 20, dtype=torch.long)
    label[2:9, 2:18] = 4  # object of class 4 (top)
    label[11:18, 2:18] = 7  # object of class 7 (bottom)
    uv_a = torch.tensor([[1, 1], [2, 2], [3, 3]])
    uv_b = torch.tensor([[5, 5], [12, 14], [15, 4]])  # on class 4, 7, 4
    g = torch.Generator().manual_seed(0)
    nm_a, nm_b = sample_non_matches(uv_a, uv_b, label > 0, 100, g, min_distance_px=3.0, label_b=label)
    own = {(1, 1): 4, (2, 2): 7, (3, 3): 4}
    got = label[nm_b[:, 1], nm_b[:, 0]]
    want = torch.tensor([own[tuple(a.tolist())] for a in nm_a])
    assert torch.equal(got, want) and 200 < len(nm_a) <= 300
    g = torch.Generator().manual_seed(0)
    _, scene_b = sample_non_matches(uv_a, uv_b, label > 0, 100, g, min_distance_px=3.0)
    assert set(label[scene_b[:, 1], scene_b[:, 0]].tolist()) == {4, 7}  # the scene scope mixes objects
    with pytest.raises(ValueError, match="non_match_scope"):
        LossConfig(non_match_scope="image")


def test_training_loss_terms_and_gradient():
    torch.manual_seed(0)
    h, w, c = 10, 12, 3
    desc_a = torch.randn(1, 3, h, w, requires_grad=True)
    desc_b = torch.randn(1, 3, h, w)
    seg = torch.zeros(1, c, h, w)
    label = torch.zeros(h, w, dtype=torch.long)
    label[2:8, 3:9] = 1
    uv = torch.tensor([[4, 4], [5, 5], [6, 3]])
    out = descriptor_training_loss(
        (desc_a, seg), (desc_b, seg), label, label, uv, uv, torch.Generator().manual_seed(0), LossConfig()
    )
    terms = out["match"] + out["non_match"] + out["background"] + out["segmentation"]
    assert abs(out["total"].item() - terms.item()) < 1e-5
    assert abs(out["segmentation"].item() - 2 * torch.log(torch.tensor(3.0)).item()) < 1e-5  # uniform logits
    out["total"].backward()
    assert desc_a.grad.abs().sum() > 0
