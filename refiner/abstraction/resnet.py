"""ResNet-18/34 encoder (BasicBlock) in plain torch, with torchvision's parameter names.

Because the names match torchvision's ``resnet18``/``resnet34`` state dicts, ImageNet weights load from a
local file with :func:`load_backbone_weights` (``torch.load(path, weights_only=True)``); the ``fc`` classifier
is not part of the encoder and is ignored. ``width`` scales every stage (64 = the standard network).
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import torch
from torch import nn

BLOCKS_PER_STAGE = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """ResNet encoder returning the four stage outputs (strides 4, 8, 16, 32).

    Input (B, 3, H, W) normalised RGB; output a list of (B, c_i, H/s_i, W/s_i) with c = width*(1, 2, 4, 8).
    """

    def __init__(self, depth: int = 34, width: int = 64):
        super().__init__()
        if depth not in BLOCKS_PER_STAGE:
            raise ValueError(f"depth must be one of {sorted(BLOCKS_PER_STAGE)}, got {depth}")
        if width < 1:
            raise ValueError(f"width must be positive, got {width}")
        self.depth = depth
        self.width = width
        self.stage_channels: tuple[int, int, int, int] = (width, width * 2, width * 4, width * 8)
        self.conv1 = nn.Conv2d(3, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        in_ch = width
        for i, (n_blocks, out_ch) in enumerate(zip(BLOCKS_PER_STAGE[depth], self.stage_channels)):
            stride = 1 if i == 0 else 2
            blocks = [BasicBlock(in_ch, out_ch, stride)]
            blocks += [BasicBlock(out_ch, out_ch) for _ in range(n_blocks - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            in_ch = out_ch

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        feats = []
        for layer in cast("tuple[nn.Module, ...]", (self.layer1, self.layer2, self.layer3, self.layer4)):
            x = layer(x)
            feats.append(x)
        return feats


def load_backbone_weights(model: ResNetEncoder, path: str | Path) -> list[str]:
    """Load a torchvision-style ResNet state dict (e.g. ImageNet weights) into ``model`` in place.

    Keys the encoder does not have (the classifier ``fc.*``) are ignored and returned. Raises
    :class:`KeyError` naming missing encoder keys and :class:`ValueError` on a shape mismatch (``refiner``
    does not import ``bench``; the CLI turns these into ``InputError``).
    """
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    own = model.state_dict()
    ignored = [k for k in state if k not in own]
    missing = [k for k in own if k not in state]
    if missing:
        raise KeyError(f"{path}: backbone weights lack {len(missing)} keys, e.g. {missing[:3]}")
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise ValueError(f"{path}: key '{k}' has shape {tuple(state[k].shape)}, model wants {tuple(v.shape)}")
    model.load_state_dict({k: state[k] for k in own}, strict=True)
    return ignored
