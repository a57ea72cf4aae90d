"""The mask-robust loss parts: a dead-zone silhouette potential and step-free feature gradients.

An abstraction's segmentation is rarely exact at the boundary: a mask 3 px too small or too large turns the
paper's loss (features compared over the union of the masks, background = 0) into a force that shrinks or
grows every object, because the step from the features to the background's 0 dominates the residual. The
robust loss (:class:`refiner.refine.RefineConfig` ``feature_region="agree"`` with ``silhouette_weight``)
separates the two sources of information:

- features are compared only where the rendered and the observed masks agree, and their image gradient is
  taken on :func:`fill_ring` (the background ring filled with neighbouring features), so no silhouette step
  enters the feature term;
- the silhouettes are compared by a region term ``L_s = w Σ_o Σ_p S_o(p) ψ_o(p)`` (``S_o`` the rendered
  indicator of object o), with the potential :func:`silhouette_potential`: zero within ``band`` pixels of the
  observed boundary (a dead zone, so boundary errors up to ``band`` pixels exert no force), ramping to +1 outside
  and −1 inside the observed mask over ``ramp`` pixels (bounded, so a wrong segment cannot dominate).
"""
from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F


def silhouette_potential(obs_inst: np.ndarray, num_objects: int, band_px: float, ramp_px: float) -> np.ndarray:
    """(N, H, W) float32 potential ψ_o per object from the observed instance map ``obs_inst`` (H, W) int
    (``i + 1`` = object i, anything else = not that object).

    ψ_o(p) = clip((d_out − band) / ramp, 0, 1) − clip((d_in − band) / ramp, 0, 1), with d_out the distance
    (pixels) from p to object o's observed mask and d_in the distance from p to its complement. An object the
    observation does not show gets ψ = 0 everywhere (no silhouette force).
    """
    obs = np.asarray(obs_inst)
    H, W = obs.shape
    out = np.zeros((num_objects, H, W), dtype=np.float32)
    ramp = max(float(ramp_px), 1e-6)
    for o in range(num_objects):
        mask = obs == o + 1
        if not mask.any():
            continue
        d_out = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
        d_in = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        out[o] = np.clip((d_out - band_px) / ramp, 0.0, 1.0) - np.clip((d_in - band_px) / ramp, 0.0, 1.0)
    return out


def fill_ring(A_R: torch.Tensor, inst: torch.Tensor) -> torch.Tensor:
    """``A_R`` (D, H, W) with every background pixel next to an object replaced by the mean of its in-mask
    3×3 neighbours (``inst`` (H, W) int, 0 = background): central differences of the result at mask pixels
    follow the feature field instead of the step to the background's 0."""
    m = (inst > 0).to(A_R.dtype)[None, None]
    num = F.avg_pool2d(A_R[None] * m, 3, stride=1, padding=1)[0]
    den = F.avg_pool2d(m, 3, stride=1, padding=1)[0]
    filled = num / den.clamp(min=1e-6)
    return torch.where(m[0] > 0, A_R, torch.where(den > 0, filled, A_R))


def instance_indicators(inst: torch.Tensor, num_objects: int, dtype=torch.float32) -> torch.Tensor:
    """(N, H, W) rendered indicator images S_o = [inst == o + 1] of an (H, W) instance map."""
    ids = torch.arange(1, num_objects + 1, device=inst.device, dtype=inst.dtype)
    return (inst[None] == ids[:, None, None]).to(dtype)
