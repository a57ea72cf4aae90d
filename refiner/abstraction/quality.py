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
    query = desc_a[:, uv_a[:, 1], uv_a[:, 0]].T.float()  # (M, D)
    table = desc_b.reshape(d, h * w).T.float()  # (HW, D)
    best = torch.empty(m, dtype=torch.long)
    for s in range(0, m, 256):  # bounded memory: 256 x HW distances
        best[s : s + 256] = torch.cdist(query[s : s + 256], table).argmin(dim=1)
    found = torch.stack([best % w, best // w], dim=1)
    err = (found - uv_b).float().norm(dim=1)
    return float((err <= threshold_px).float().mean()), m


def mask_iou(pred, gt) -> float:
    """Intersection over union of two (H, W) bool masks (numpy); 1.0 when both are empty."""
    import numpy as np

    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    union = int((pred | gt).sum())
    return 1.0 if union == 0 else float((pred & gt).sum()) / union


def boundary_error_px(pred, gt) -> float:
    """Mean symmetric distance in pixels between the contours of two (H, W) bool masks (numpy): every contour
    pixel of one mask to the nearest contour pixel of the other, averaged over both contours; nan if either
    mask is empty. Measure it at the image's full resolution (640x480 for YCB-Video)."""
    import cv2
    import numpy as np

    def contour(mask):
        m = mask.astype(np.uint8)
        return (m - cv2.erode(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)) > 0

    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    if not pred.any() or not gt.any():
        return float("nan")
    cp, cg = contour(pred), contour(gt)
    dist_to_g = cv2.distanceTransform((~cg).astype(np.uint8), cv2.DIST_L2, 5)
    dist_to_p = cv2.distanceTransform((~cp).astype(np.uint8), cv2.DIST_L2, 5)
    d = np.concatenate([dist_to_g[cp], dist_to_p[cg]])
    return float(d.mean())
