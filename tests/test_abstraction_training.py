"""Training smoke test on GL-free toy pairs: loss finite and not exploding, checkpoint resume is exact."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from refiner.abstraction.loss import LossConfig
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.quality import match_accuracy
from refiner.abstraction.training import (
    DescriptorTrainer,
    TrainConfig,
    TrainingPair,
    export_weights,
    load_network,
)

torch.set_num_threads(1)
H, W = 32, 40


def toy_pair(index: int) -> TrainingPair:
    """A textured square on noise; B is A's square shifted by a per-index offset on a new background."""
    rng = np.random.default_rng(index)
    tex = rng.integers(0, 256, (12, 12, 3), dtype=np.uint8)
    dx, dy = (int(v) for v in rng.integers(-6, 7, 2))
    rgb_a = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb_b = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    label_a = np.zeros((H, W), np.int64)
    label_b = np.zeros((H, W), np.int64)
    y0, x0 = 10, 14
    rgb_a[y0 : y0 + 12, x0 : x0 + 12] = tex
    label_a[y0 : y0 + 12, x0 : x0 + 12] = 1
    rgb_b[y0 + dy : y0 + dy + 12, x0 + dx : x0 + dx + 12] = tex
    label_b[y0 + dy : y0 + dy + 12, x0 + dx : x0 + dx + 12] = 1
    ys, xs = np.mgrid[y0 : y0 + 12, x0 : x0 + 12]
    uv_a = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.int64)
    return TrainingPair(rgb_a, label_a, rgb_b, label_b, uv_a, uv_a + np.array([dx, dy]))


def _trainer(seed=0):
    torch.manual_seed(seed)
    net = DescriptorNet(descriptor_dim=3, num_classes=2, depth=18, width=8)
    cfg = TrainConfig(seed=seed, loss=LossConfig(non_matches_per_match=20))
    return DescriptorTrainer(net, toy_pair, cfg)


def test_two_steps_give_finite_sane_losses():
    tr = _trainer()
    first = tr.step()
    second = tr.step()
    for terms in (first, second):
        assert all(math.isfinite(v) for v in terms.values())
        assert 0 < terms["total"] < 50
    assert second["total"] < 2 * first["total"]  # no blow-up
    assert tr.step_count == 2 and len(tr.history) == 2 and tr.cpu_seconds > 0


def test_resume_gives_identical_next_loss(tmp_path):
    tr = _trainer()
    tr.step()
    tr.step()
    ckpt = tr.save(tmp_path / "ckpt.pt")
    assert not (tmp_path / "ckpt.pt.tmp").exists()
    expected = tr.step()["total"]
    resumed = _trainer(seed=0)
    torch.manual_seed(123)  # a different global RNG state must not matter
    resumed.load(ckpt)
    assert resumed.step_count == 2
    assert resumed.step()["total"] == pytest.approx(expected, rel=1e-6, abs=1e-7)


def test_resume_uses_this_runs_learning_rate(tmp_path):
    """A resumed run with another --lr must train with it (Adam's saved state would otherwise restore the old lr)."""
    tr = _trainer()
    tr.step()
    ckpt = tr.save(tmp_path / "ckpt.pt")
    torch.manual_seed(0)
    net = DescriptorNet(descriptor_dim=3, num_classes=2, depth=18, width=8)
    resumed = DescriptorTrainer(net, toy_pair, TrainConfig(lr=3e-5, seed=0, loss=LossConfig(non_matches_per_match=20)))
    resumed.load(ckpt)
    assert [g["lr"] for g in resumed.optimizer.param_groups] == [3e-5]
    assert resumed.optimizer.state_dict()["state"]  # Adam's moments came back with the checkpoint


def test_export_and_load_network(tmp_path):
    tr = _trainer()
    tr.step()
    path = export_weights(tr.state(), tmp_path / "net.pt")
    net = load_network(path)
    assert not net.training
    x = torch.randn(1, 3, H, W)
    tr.net.eval()
    with torch.no_grad():
        assert torch.allclose(net(x)[0], tr.net(x)[0], atol=1e-5)
    torch.save({"format": "other"}, tmp_path / "junk.pt")
    with pytest.raises(ValueError, match="not an arc6d"):
        load_network(tmp_path / "junk.pt")


def test_match_accuracy_on_known_fields():
    desc = torch.zeros(2, 8, 10)
    ys, xs = torch.meshgrid(torch.arange(8.0), torch.arange(10.0), indexing="ij")
    desc[0], desc[1] = xs, ys  # unique descriptor per pixel
    uv = torch.tensor([[1, 2], [9, 7], [4, 4]])
    frac, m = match_accuracy(desc, desc, uv, uv)
    assert m == 3 and frac == 1.0
    frac, _ = match_accuracy(desc, desc, uv, uv + torch.tensor([6, 0]))  # truth 6 px away -> miss
    assert frac == 0.0


def test_networks_narrower_than_the_minimum_are_refused():
    from refiner.training_defaults import MIN_WIDTH

    with pytest.raises(ValueError, match="width must be >= 8"):
        DescriptorNet(descriptor_dim=3, num_classes=2, depth=18, width=MIN_WIDTH - 4)
    assert DescriptorNet(descriptor_dim=3, num_classes=2, depth=18, width=MIN_WIDTH).config["width"] == MIN_WIDTH
