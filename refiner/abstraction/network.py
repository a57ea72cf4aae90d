"""DescriptorNet: ResNet encoder + Light-Weight RefineNet decoder with a descriptor and a segmentation head."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from refiner.abstraction.refinenet import LightWeightRefineNet
from refiner.abstraction.resnet import ResNetEncoder
from refiner.training_defaults import MIN_WIDTH

# ImageNet normalisation (the backbone weights expect it).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class DescriptorNet(nn.Module):
    """Dense descriptors and segmentation at input resolution.

    ``forward(x)``: x (B, 3, H, W) normalised RGB (see :func:`normalize_rgb`) ->
    ``(desc (B, D, H, W), seg (B, C, H, W) logits)``; the stride-4 head is upsampled bilinearly.
    """

    checkpoint_extra: dict  # set by refiner.abstraction.training.load_network (e.g. the training resolution)

    def __init__(self, descriptor_dim: int = 3, num_classes: int = 22, depth: int = 34, width: int = 64):
        if width < MIN_WIDTH:
            raise ValueError(
                f"DescriptorNet width must be >= {MIN_WIDTH}, got {width}: narrower networks corrupt "
                "memory in torch 2.13's oneDNN convolution backward on AVX2 CPUs (seen: width 2, 4, 6)"
            )
        super().__init__()
        self.config = dict(descriptor_dim=descriptor_dim, num_classes=num_classes, depth=depth, width=width)
        self.descriptor_dim = descriptor_dim
        self.num_classes = num_classes
        self.encoder = ResNetEncoder(depth=depth, width=width)
        self.decoder = LightWeightRefineNet(self.encoder.stage_channels, width, descriptor_dim + num_classes)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        head = self.decoder(self.encoder(x))
        head = F.interpolate(head, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return head[:, : self.descriptor_dim], head[:, self.descriptor_dim :]


def normalize_rgb(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) float RGB in [0, 1] -> ImageNet-normalised input (differentiable)."""
    mean = torch.tensor(IMAGENET_MEAN, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    return (rgb - mean) / std


def uint8_to_input(rgb: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(H, W, 3) or (B, H, W, 3) uint8 RGB -> (B, 3, H, W) float32 normalised network input."""
    t = torch.as_tensor(rgb)
    if t.ndim == 3:
        t = t[None]
    if t.ndim != 4 or t.shape[-1] != 3:
        raise ValueError(f"expected (H, W, 3) or (B, H, W, 3) RGB, got shape {tuple(t.shape)}")
    return normalize_rgb(t.permute(0, 3, 1, 2).float() / 255.0)
