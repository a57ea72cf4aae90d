"""LearnedAbstraction (RGB -> A_O), RenderAbstraction (gradient through the network), fused-feature files."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from refiner.abstraction import LearnedAbstraction, RenderAbstraction, color_meshes, load_fused_features, save_fused
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.training import CHECKPOINT_FORMAT
from refiner.mesh import Mesh

torch.set_num_threads(1)


@pytest.fixture
def checkpoint(tmp_path):
    torch.manual_seed(0)
    net = DescriptorNet(descriptor_dim=3, num_classes=3, depth=18, width=8)
    path = tmp_path / "net.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "net_config": net.config, "model": net.state_dict(), "step": 0}, path)
    return path


def test_learned_abstraction_shapes_and_background_mask(checkpoint):
    rgb = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    abstraction = LearnedAbstraction(checkpoint)
    A, label = abstraction.predict(rgb)
    assert A.shape == (3, 24, 32) and A.dtype == torch.float32 and label.shape == (24, 32)
    assert (A[:, label == 0] == 0).all()
    raw = LearnedAbstraction(checkpoint, mask_background=False)(rgb)
    assert torch.allclose(A[:, label > 0], raw[:, label > 0], atol=1e-5)
    half = LearnedAbstraction(checkpoint, network_width_px=16)  # run at half size, outputs at full size
    A_half, label_half = half.predict(rgb)
    assert A_half.shape == (3, 24, 32) and label_half.shape == (24, 32)
    assert not torch.allclose(A_half, A)


def test_render_abstraction_backward_matches_finite_differences(checkpoint):
    rng = np.random.default_rng(1)
    h, w = 16, 16
    inst = np.zeros((h, w), np.int32)
    inst[4:12, 3:13] = 1
    gbuf = SimpleNamespace(inst=inst, feat=rng.uniform(0.2, 0.8, (h, w, 3)).astype(np.float32))
    ra = RenderAbstraction(LearnedAbstraction(checkpoint))
    image, A_R, backward = ra(gbuf)
    assert image.shape == (3, h, w) and A_R.shape == (3, h, w)
    assert (image[:, 0, 0] == 0).all()  # background colour
    dL = torch.randn(3, h, w, generator=torch.Generator().manual_seed(0))
    grad = backward(dL)
    assert grad.shape == (3, h, w)
    c, y, x, eps = 1, 7, 8, 3e-3
    plus, minus = gbuf.feat.copy(), gbuf.feat.copy()
    plus[y, x, c] += eps
    minus[y, x, c] -= eps
    lp = (ra(SimpleNamespace(inst=inst, feat=plus))[1] * dL).sum()
    lm = (ra(SimpleNamespace(inst=inst, feat=minus))[1] * dL).sum()
    fd = float(lp - lm) / (2 * eps)
    assert fd == pytest.approx(float(grad[c, y, x]), rel=0.05, abs=1e-3)
    with pytest.raises(ValueError):
        ra(SimpleNamespace(inst=inst, feat=None))


def test_color_meshes_samples_texture_at_uv():
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[0, 1] = (255, 0, 0)  # top-right texel = uv (1, 1) in OBJ v-up convention
    mesh = Mesh("m", np.zeros((2, 3)), np.zeros((0, 3)), uv=np.array([[1.0, 1.0], [0.0, 0.0]]), texture=tex)
    plain = Mesh("p", np.zeros((1, 3)), np.zeros((0, 3)))
    coloured, grey = color_meshes([mesh, plain])
    assert np.allclose(coloured.features, [[1, 0, 0], [0, 0, 0]])
    assert np.allclose(grey.features, 0.5)


def test_fused_feature_files_roundtrip_and_reject_bad(tmp_path):
    feats = np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32)
    save_fused(tmp_path, "002_master_chef_can", feats, "abc", {"voxels": 5000})
    loaded = load_fused_features(tmp_path)
    assert list(loaded) == ["002_master_chef_can"] and np.array_equal(loaded["002_master_chef_can"], feats)
    np.savez(tmp_path / "bad.npz", features=feats, vertex_count=np.int64(11))
    with pytest.raises(ValueError, match="bad.npz"):
        load_fused_features(tmp_path)
