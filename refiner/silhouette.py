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


WINDOW_3X3: tuple[tuple[int, int], ...] = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1))
"""The 3×3 window in raster order, the order in which :func:`fill_ring` sums it."""


def fill_ring(A_R: torch.Tensor, inst: torch.Tensor) -> torch.Tensor:
    """``A_R`` (D, H, W) with every background pixel next to an object replaced by the mean of its in-mask
    3×3 neighbours (``inst`` (H, W) int, 0 = background): central differences of the result at mask pixels
    follow the feature field instead of the step to the background's 0.

    Only the ring pixels (background with an object pixel in the 3×3 window) change; their value is
    ``(Σ A·m / 9) / (Σ m / 9)`` summed over the window in raster order (:data:`WINDOW_3X3`; outside the
    image counts as background), the arithmetic of ``avg_pool2d(A·m) / avg_pool2d(m)``, computed at the
    ring pixels only. Returns a new (D, H, W) tensor."""
    D, H, W = A_R.shape
    m = inst > 0
    mp = F.pad(m, (1, 1, 1, 1))
    near = torch.zeros_like(m)
    for dy, dx in WINDOW_3X3:
        near |= mp[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W]
    ring = torch.nonzero((near & ~m).reshape(-1)).squeeze(1)
    out = A_R.clone(memory_format=torch.contiguous_format)
    if len(ring) == 0 or D == 0:
        return out
    y, x = ring // W, ring % W
    A_flat = out.reshape(D, H * W)  # a view of out; the ring pixels read as background (weight 0) below
    m_flat = m.reshape(-1)
    num = torch.zeros((D, len(ring)), dtype=A_R.dtype, device=A_R.device)
    cnt = torch.zeros(len(ring), dtype=A_R.dtype, device=A_R.device)
    for dy, dx in WINDOW_3X3:
        yy, xx = y + dy, x + dx
        inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
        q = yy.clamp(0, H - 1) * W + xx.clamp(0, W - 1)
        w = (m_flat[q] & inside).to(A_R.dtype)
        num += A_flat[:, q] * w
        cnt += w
    A_flat[:, ring] = (num / 9) / (cnt / 9).clamp(min=1e-6)
    return out


def instance_indicators(inst: torch.Tensor, num_objects: int, dtype=torch.float32) -> torch.Tensor:
    """(N, H, W) rendered indicator images S_o = [inst == o + 1] of an (H, W) instance map."""
    ids = torch.arange(1, num_objects + 1, device=inst.device, dtype=inst.dtype)
    return (inst[None] == ids[:, None, None]).to(dtype)
