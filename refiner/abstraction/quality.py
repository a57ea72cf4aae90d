"""Descriptor quality: how often the nearest descriptor in B lands near the true correspondence."""
from __future__ import annotations

import torch


def match_accuracy(
    desc_a: torch.Tensor, desc_b: torch.Tensor, uv_a: torch.Tensor, uv_b: torch.Tensor, threshold_px: float = 5.0
) -> tuple[float, int]:
    """Fraction of matches whose nearest-descriptor pixel in all of B is within ``threshold_px`` of ``uv_b``.

    desc_a, desc_b (D, H, W); uv_a, uv_b (M, 2) long (x, y). Returns (fraction, M); (nan, 0) without matches.
    """
    m = uv_a.shape[0]
    if m == 0:
        return float("nan"), 0
    d, h, w = desc_b.shape
    query = desc_a[:, uv_a[:, 1], uv_a[:, 0]].T.float()           # (M, D)
    table = desc_b.reshape(d, h * w).T.float()                     # (HW, D)
    best = torch.empty(m, dtype=torch.long)
    for s in range(0, m, 256):                                      # bounded memory: 256 x HW distances
        best[s : s + 256] = torch.cdist(query[s : s + 256], table).argmin(dim=1)
    found = torch.stack([best % w, best // w], dim=1)
    err = (found - uv_b).float().norm(dim=1)
    return float((err <= threshold_px).float().mean()), m
