"""DescriptorNet, its ResNet encoder (torchvision names) and the Light-Weight RefineNet decoder."""

from __future__ import annotations

import pytest
import torch

from refiner.abstraction.network import DescriptorNet, uint8_to_input
from refiner.abstraction.refinenet import ChainedResidualPooling
from refiner.abstraction.resnet import ResNetEncoder, load_backbone_weights

torch.set_num_threads(1)

# The state-dict keys of torchvision.models.resnet34() (218 keys, in torchvision's order).
TORCHVISION_RESNET34_KEYS = [
    "conv1.weight",
    "bn1.weight",
    "bn1.bias",
    "bn1.running_mean",
    "bn1.running_var",
    "bn1.num_batches_tracked",
    "layer1.0.conv1.weight",
    "layer1.0.bn1.weight",
    "layer1.0.bn1.bias",
    "layer1.0.bn1.running_mean",
    "layer1.0.bn1.running_var",
    "layer1.0.bn1.num_batches_tracked",
    "layer1.0.conv2.weight",
    "layer1.0.bn2.weight",
    "layer1.0.bn2.bias",
    "layer1.0.bn2.running_mean",
    "layer1.0.bn2.running_var",
    "layer1.0.bn2.num_batches_tracked",
    "layer1.1.conv1.weight",
    "layer1.1.bn1.weight",
    "layer1.1.bn1.bias",
    "layer1.1.bn1.running_mean",
    "layer1.1.bn1.running_var",
    "layer1.1.bn1.num_batches_tracked",
    "layer1.1.conv2.weight",
    "layer1.1.bn2.weight",
    "layer1.1.bn2.bias",
    "layer1.1.bn2.running_mean",
    "layer1.1.bn2.running_var",
    "layer1.1.bn2.num_batches_tracked",
    "layer1.2.conv1.weight",
    "layer1.2.bn1.weight",
    "layer1.2.bn1.bias",
    "layer1.2.bn1.running_mean",
    "layer1.2.bn1.running_var",
    "layer1.2.bn1.num_batches_tracked",
    "layer1.2.conv2.weight",
    "layer1.2.bn2.weight",
    "layer1.2.bn2.bias",
    "layer1.2.bn2.running_mean",
    "layer1.2.bn2.running_var",
    "layer1.2.bn2.num_batches_tracked",
    "layer2.0.conv1.weight",
    "layer2.0.bn1.weight",
    "layer2.0.bn1.bias",
    "layer2.0.bn1.running_mean",
    "layer2.0.bn1.running_var",
    "layer2.0.bn1.num_batches_tracked",
    "layer2.0.conv2.weight",
    "layer2.0.bn2.weight",
    "layer2.0.bn2.bias",
    "layer2.0.bn2.running_mean",
    "layer2.0.bn2.running_var",
    "layer2.0.bn2.num_batches_tracked",
    "layer2.0.downsample.0.weight",
    "layer2.0.downsample.1.weight",
    "layer2.0.downsample.1.bias",
    "layer2.0.downsample.1.running_mean",
    "layer2.0.downsample.1.running_var",
    "layer2.0.downsample.1.num_batches_tracked",
    "layer2.1.conv1.weight",
    "layer2.1.bn1.weight",
    "layer2.1.bn1.bias",
    "layer2.1.bn1.running_mean",
    "layer2.1.bn1.running_var",
    "layer2.1.bn1.num_batches_tracked",
    "layer2.1.conv2.weight",
    "layer2.1.bn2.weight",
    "layer2.1.bn2.bias",
    "layer2.1.bn2.running_mean",
    "layer2.1.bn2.running_var",
    "layer2.1.bn2.num_batches_tracked",
    "layer2.2.conv1.weight",
    "layer2.2.bn1.weight",
    "layer2.2.bn1.bias",
    "layer2.2.bn1.running_mean",
    "layer2.2.bn1.running_var",
    "layer2.2.bn1.num_batches_tracked",
    "layer2.2.conv2.weight",
    "layer2.2.bn2.weight",
    "layer2.2.bn2.bias",
    "layer2.2.bn2.running_mean",
    "layer2.2.bn2.running_var",
    "layer2.2.bn2.num_batches_tracked",
    "layer2.3.conv1.weight",
    "layer2.3.bn1.weight",
    "layer2.3.bn1.bias",
    "layer2.3.bn1.running_mean",
    "layer2.3.bn1.running_var",
    "layer2.3.bn1.num_batches_tracked",
    "layer2.3.conv2.weight",
    "layer2.3.bn2.weight",
    "layer2.3.bn2.bias",
    "layer2.3.bn2.running_mean",
    "layer2.3.bn2.running_var",
    "layer2.3.bn2.num_batches_tracked",
    "layer3.0.conv1.weight",
    "layer3.0.bn1.weight",
    "layer3.0.bn1.bias",
    "layer3.0.bn1.running_mean",
    "layer3.0.bn1.running_var",
    "layer3.0.bn1.num_batches_tracked",
    "layer3.0.conv2.weight",
    "layer3.0.bn2.weight",
    "layer3.0.bn2.bias",
    "layer3.0.bn2.running_mean",
    "layer3.0.bn2.running_var",
    "layer3.0.bn2.num_batches_tracked",
    "layer3.0.downsample.0.weight",
    "layer3.0.downsample.1.weight",
    "layer3.0.downsample.1.bias",
    "layer3.0.downsample.1.running_mean",
    "layer3.0.downsample.1.running_var",
    "layer3.0.downsample.1.num_batches_tracked",
    "layer3.1.conv1.weight",
    "layer3.1.bn1.weight",
    "layer3.1.bn1.bias",
    "layer3.1.bn1.running_mean",
    "layer3.1.bn1.running_var",
    "layer3.1.bn1.num_batches_tracked",
    "layer3.1.conv2.weight",
    "layer3.1.bn2.weight",
    "layer3.1.bn2.bias",
    "layer3.1.bn2.running_mean",
    "layer3.1.bn2.running_var",
    "layer3.1.bn2.num_batches_tracked",
    "layer3.2.conv1.weight",
    "layer3.2.bn1.weight",
    "layer3.2.bn1.bias",
    "layer3.2.bn1.running_mean",
    "layer3.2.bn1.running_var",
    "layer3.2.bn1.num_batches_tracked",
    "layer3.2.conv2.weight",
    "layer3.2.bn2.weight",
    "layer3.2.bn2.bias",
    "layer3.2.bn2.running_mean",
    "layer3.2.bn2.running_var",
    "layer3.2.bn2.num_batches_tracked",
    "layer3.3.conv1.weight",
    "layer3.3.bn1.weight",
    "layer3.3.bn1.bias",
    "layer3.3.bn1.running_mean",
    "layer3.3.bn1.running_var",
    "layer3.3.bn1.num_batches_tracked",
    "layer3.3.conv2.weight",
    "layer3.3.bn2.weight",
    "layer3.3.bn2.bias",
    "layer3.3.bn2.running_mean",
    "layer3.3.bn2.running_var",
    "layer3.3.bn2.num_batches_tracked",
    "layer3.4.conv1.weight",
    "layer3.4.bn1.weight",
    "layer3.4.bn1.bias",
    "layer3.4.bn1.running_mean",
    "layer3.4.bn1.running_var",
    "layer3.4.bn1.num_batches_tracked",
    "layer3.4.conv2.weight",
    "layer3.4.bn2.weight",
    "layer3.4.bn2.bias",
    "layer3.4.bn2.running_mean",
    "layer3.4.bn2.running_var",
    "layer3.4.bn2.num_batches_tracked",
    "layer3.5.conv1.weight",
    "layer3.5.bn1.weight",
    "layer3.5.bn1.bias",
    "layer3.5.bn1.running_mean",
    "layer3.5.bn1.running_var",
    "layer3.5.bn1.num_batches_tracked",
    "layer3.5.conv2.weight",
    "layer3.5.bn2.weight",
    "layer3.5.bn2.bias",
    "layer3.5.bn2.running_mean",
    "layer3.5.bn2.running_var",
    "layer3.5.bn2.num_batches_tracked",
    "layer4.0.conv1.weight",
    "layer4.0.bn1.weight",
    "layer4.0.bn1.bias",
    "layer4.0.bn1.running_mean",
    "layer4.0.bn1.running_var",
    "layer4.0.bn1.num_batches_tracked",
    "layer4.0.conv2.weight",
    "layer4.0.bn2.weight",
    "layer4.0.bn2.bias",
    "layer4.0.bn2.running_mean",
    "layer4.0.bn2.running_var",
    "layer4.0.bn2.num_batches_tracked",
    "layer4.0.downsample.0.weight",
    "layer4.0.downsample.1.weight",
    "layer4.0.downsample.1.bias",
    "layer4.0.downsample.1.running_mean",
    "layer4.0.downsample.1.running_var",
    "layer4.0.downsample.1.num_batches_tracked",
    "layer4.1.conv1.weight",
    "layer4.1.bn1.weight",
    "layer4.1.bn1.bias",
    "layer4.1.bn1.running_mean",
    "layer4.1.bn1.running_var",
    "layer4.1.bn1.num_batches_tracked",
    "layer4.1.conv2.weight",
    "layer4.1.bn2.weight",
    "layer4.1.bn2.bias",
    "layer4.1.bn2.running_mean",
    "layer4.1.bn2.running_var",
    "layer4.1.bn2.num_batches_tracked",
    "layer4.2.conv1.weight",
    "layer4.2.bn1.weight",
    "layer4.2.bn1.bias",
    "layer4.2.bn1.running_mean",
    "layer4.2.bn1.running_var",
    "layer4.2.bn1.num_batches_tracked",
    "layer4.2.conv2.weight",
    "layer4.2.bn2.weight",
    "layer4.2.bn2.bias",
    "layer4.2.bn2.running_mean",
    "layer4.2.bn2.running_var",
    "layer4.2.bn2.num_batches_tracked",
    "fc.weight",
    "fc.bias",
]


def test_resnet34_parameter_names_match_torchvision():
    enc = ResNetEncoder(depth=34, width=64)
    own = list(enc.state_dict())
    expected = [k for k in TORCHVISION_RESNET34_KEYS if not k.startswith("fc.")]
    assert len(TORCHVISION_RESNET34_KEYS) == 218
    assert own == expected
    sd = enc.state_dict()
    assert tuple(sd["conv1.weight"].shape) == (64, 3, 7, 7)
    assert tuple(sd["layer2.0.downsample.0.weight"].shape) == (128, 64, 1, 1)
    assert tuple(sd["layer4.2.conv2.weight"].shape) == (512, 512, 3, 3)


def test_load_backbone_weights_roundtrip_and_ignores_fc(tmp_path):
    torch.manual_seed(0)
    src = ResNetEncoder(depth=18, width=8)
    for p in src.parameters():
        p.data.normal_()
    state = dict(src.state_dict())
    state["fc.weight"] = torch.zeros(1000, 64)
    state["fc.bias"] = torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    dst = ResNetEncoder(depth=18, width=8)
    ignored = load_backbone_weights(dst, path)
    assert sorted(ignored) == ["fc.bias", "fc.weight"]
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k


def test_load_backbone_weights_rejects_wrong_width(tmp_path):
    path = tmp_path / "w16.pth"
    torch.save(ResNetEncoder(depth=18, width=16).state_dict(), path)
    with pytest.raises(ValueError, match="shape"):
        load_backbone_weights(ResNetEncoder(depth=18, width=8), path)
    torch.save({"conv1.weight": torch.zeros(8, 3, 7, 7)}, path)
    with pytest.raises(KeyError, match="lack"):
        load_backbone_weights(ResNetEncoder(depth=18, width=8), path)


def test_crp_is_sum_of_pooled_convolutions():
    crp = ChainedResidualPooling(2, n_stages=4)
    for conv in crp.convs:
        torch.nn.init.zeros_(conv.weight)
    x = torch.randn(1, 2, 7, 9)
    assert torch.equal(crp(x), x)  # zero convolutions: only the identity path
    for conv in crp.convs:
        with torch.no_grad():
            conv.weight.copy_(torch.eye(2).view(2, 2, 1, 1))
    pooled = torch.nn.functional.max_pool2d
    p1 = pooled(x, 5, 1, 2)
    p2 = pooled(p1, 5, 1, 2)
    p3 = pooled(p2, 5, 1, 2)
    p4 = pooled(p3, 5, 1, 2)
    assert torch.allclose(crp(x), x + p1 + p2 + p3 + p4, atol=1e-6)


@pytest.mark.parametrize("depth,width", [(18, 8), (34, 8)])
def test_output_shapes_at_input_resolution(depth, width):
    net = DescriptorNet(descriptor_dim=3, num_classes=5, depth=depth, width=width).eval()
    with torch.no_grad():
        desc, seg = net(torch.randn(2, 3, 50, 66))  # not a multiple of 32
    assert desc.shape == (2, 3, 50, 66)
    assert seg.shape == (2, 5, 50, 66)


def test_channels_last_and_bf16_autocast_agree_with_fp32():
    torch.manual_seed(1)
    net = DescriptorNet(descriptor_dim=3, num_classes=4, depth=18, width=8).eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        ref, _ = net(x)
        net_cl = net.to(memory_format=torch.channels_last)
        cl, _ = net_cl(x.contiguous(memory_format=torch.channels_last))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf, _ = net_cl(x.contiguous(memory_format=torch.channels_last))
    assert torch.allclose(cl, ref, atol=1e-4)
    assert bf.dtype == torch.bfloat16
    rel = (bf.float() - ref).norm() / ref.norm()
    assert rel < 0.1


def test_uint8_input_is_imagenet_normalised():
    rgb = torch.full((4, 5, 3), 255, dtype=torch.uint8).numpy()
    x = uint8_to_input(rgb)
    assert x.shape == (1, 3, 4, 5)
    assert torch.allclose(x[0, :, 0, 0], torch.tensor([(1 - 0.485) / 0.229, (1 - 0.456) / 0.224, (1 - 0.406) / 0.225]))
    with pytest.raises(ValueError):
        uint8_to_input(rgb[..., :2])
