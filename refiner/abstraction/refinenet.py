"""Light-Weight RefineNet decoder (Nekrasov et al. 2018) over a four-stage encoder.

Stage widths follow the ResNet-34 variant of the notes, scaled by ``width / 64``: the deepest stage is
projected to 8*width (512), the others to 4*width (256) channels. Output at stride 4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv1x1(in_ch: int, out_ch: int) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, 1, bias=False)


class ChainedResidualPooling(nn.Module):
    """CRP: ``n_stages`` of [maxpool 5x5/s1/p2 -> 1x1 conv, no bias], each added to a running sum."""

    def __init__(self, channels: int, n_stages: int = 4):
        super().__init__()
        self.convs = nn.ModuleList(conv1x1(channels, channels) for _ in range(n_stages))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        total = x
        path = x
        for conv in self.convs:
            path = conv(F.max_pool2d(path, 5, stride=1, padding=2))
            total = total + path
        return total


class LightWeightRefineNet(nn.Module):
    """Decoder: (features at strides 4, 8, 16, 32) -> (B, out_channels, H/4, W/4).

    ``stage_channels`` are the encoder's channel counts (shallow to deep); ``width`` the scaled base (64 for the
    standard network, giving 512/256 decoder channels).
    """

    def __init__(self, stage_channels: tuple[int, int, int, int], width: int, out_channels: int):
        super().__init__()
        deep_ch, mid_ch = 8 * width, 4 * width
        c1, c2, c3, c4 = stage_channels
        self.proj4 = conv1x1(c4, deep_ch)
        self.crp4 = ChainedResidualPooling(deep_ch)
        self.adapt4 = conv1x1(deep_ch, mid_ch)
        self.proj3 = conv1x1(c3, mid_ch)
        self.crp3 = ChainedResidualPooling(mid_ch)
        self.adapt3 = conv1x1(mid_ch, mid_ch)
        self.proj2 = conv1x1(c2, mid_ch)
        self.crp2 = ChainedResidualPooling(mid_ch)
        self.adapt2 = conv1x1(mid_ch, mid_ch)
        self.proj1 = conv1x1(c1, mid_ch)
        self.crp1 = ChainedResidualPooling(mid_ch)
        self.classifier = nn.Conv2d(mid_ch, out_channels, 3, padding=1, bias=True)

    @staticmethod
    def _up(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        l1, l2, l3, l4 = feats
        x = self.crp4(F.relu(self.proj4(l4)))
        x = self._up(self.adapt4(x), l3)
        x = self.crp3(F.relu(self.proj3(l3) + x))
        x = self._up(self.adapt3(x), l2)
        x = self.crp2(F.relu(self.proj2(l2) + x))
        x = self._up(self.adapt2(x), l1)
        x = self.crp1(F.relu(self.proj1(l1) + x))
        return self.classifier(x)
