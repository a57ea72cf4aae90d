"""Depth term of the render-and-compare loss (RGB-D refinement; beyond the paper).

Per pixel ``p`` of object ``o``'s rendered mask with observed depth ``z_O(p) > 0`` (0 = no reading, ignored),
the residual is ``r = z_R(p) − z_O(p)`` in metres (rendered minus observed camera-frame z). In normalised
units ``u = r / scale_m`` (``scale_m`` = :data:`DEPTH_SCALE_M`, 1 cm: a 1 cm depth error costs as much as a
unit difference of one abstract channel) the robust per-pixel cost is a truncated Huber function

    ρ(u) = u²  (|u| ≤ 1),   2|u| − 1  (|u| > 1);    cost(p) = w · (ρ(u) − τ)  if |r| < outlier_m, else 0,

with ``τ = ρ(outlier_m / scale_m)`` (so the cost is continuous and ≤ 0) and ``w`` the depth weight.
Pixels with ``r > outlier_m`` — the observed surface clearly IN FRONT of the rendered one — are an occluder
(not modelled), pixels with ``r < −outlier_m`` see something far behind the object (the silhouette overlaps
background); both cost 0, exactly like a pixel the object does not cover. A covered pixel whose depth
matches costs up to −w·τ, so the silhouettes are drawn to cover the observed surface where it agrees.

Pose gradient, the two LightDR rules (δ = (a, b, c, α, β, γ) object frame, :mod:`refiner.lightdr`):

- **interior** (every in-mask inlier pixel): the rendered depth moves with the surface point X and slides
  with the image, ``dz_R(p)/dX_cam = e_zᵀ − ∇z_Rᵀ J_proj`` (∇z_R: differences of the object's own rendered
  depth, one-sided at its silhouette), times ``dcost/dz_R = w ρ'(u) / scale_m``;
- **silhouette** (LightDR's image-gradient rule on the object's coverage ``m_o`` at its one-pixel dilation
  ring): a ring pixel p would cost ``cost(p)`` if covered (p's own observed depth against the surface point
  of its in-mask neighbour, the point LightDR copies to it), so ``dL/dd(p) = −cost(p) ∇m_o(p)`` (central
  differences), mapped through ``J_proj``. This is the forward difference of growing the silhouette: it
  pulls an edge outward onto observed surface that agrees, and is zero where the ring sees background or
  an occluder — so a correctly placed, partly occluded object feels no spurious pull.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from refiner.lightdr import DilatedPixels, _as_tensor, point_gradient_to_pose

DEPTH_SCALE_M = 0.01
"""Depth residual that counts as one abstract unit (metres): ``u = r / DEPTH_SCALE_M``."""
DEPTH_OUTLIER_M = 0.05
"""|rendered − observed depth| beyond which a pixel is an outlier (occluder in front / background behind)."""


def huber(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Huber function of normalised residuals ``u`` with threshold 1 -> (ρ(u), dρ/du), same shape."""
    a = u.abs()
    quad = a <= 1.0
    return torch.where(quad, u * u, 2.0 * a - 1.0), torch.where(quad, 2.0 * u, 2.0 * torch.sign(u))


def _same_instance_neighbours(inst_flat: torch.Tensor, pix: torch.Tensor, H: int, W: int):
    """Flat indices of the left / right / up / down neighbours of ``pix`` (P,), replaced by the pixel itself
    where the neighbour is outside the image or of another instance."""
    x = pix % W
    own = inst_flat[pix]
    nbs = [
        torch.where(x > 0, pix - 1, pix),
        torch.where(x < W - 1, pix + 1, pix),
        torch.where(pix >= W, pix - W, pix),
        torch.where(pix < (H - 1) * W, pix + W, pix),
    ]
    return [torch.where(inst_flat[nb] != own, pix, nb) for nb in nbs]


def depth_loss_and_gradient(
    gbuf,
    pixels: DilatedPixels,
    depth_obs: torch.Tensor,
    T_cam_obj,
    K,
    *,
    weight: float,
    scale_m: float = DEPTH_SCALE_M,
    outlier_m: float = DEPTH_OUTLIER_M,
) -> tuple[float, torch.Tensor]:
    """Depth loss and its pose gradient for one iteration (see module doc).

    ``gbuf``: the G-buffer rendered at ``T_cam_obj`` (``inst`` (H, W), ``depth`` (H, W) metres; numpy or
    torch); ``pixels``: its LightDR dilated pixels (:func:`refiner.lightdr.gbuffer_pixels`); ``depth_obs``
    (H, W) torch observed depth in metres, 0 = no reading (its device is used); ``T_cam_obj`` (N, 4, 4)
    object-to-camera, metres; ``K`` (3, 3) pixels; ``weight`` w ≥ 0; ``scale_m``, ``outlier_m`` metres.
    Returns ``(L, dL/dδ)``: L a float (≤ 0), dL/dδ (N, 6) float32 object frame (translation per metre,
    rotation per radian).
    """
    device = depth_obs.device
    H, W = pixels.height, pixels.width
    if tuple(depth_obs.shape) != (H, W):
        raise ValueError(f"depth_obs must be (H, W) = ({H}, {W}) like the render, got {tuple(depth_obs.shape)}")
    f = _surface(gbuf, pixels, T_cam_obj, K, device)
    zO = depth_obs.to(torch.float32).reshape(-1).index_select(0, pixels.pix)

    r = f.zc - zO
    inlier = (zO > 0) & (r.abs() < outlier_m)
    rho, drho = huber(r / scale_m)
    c = outlier_m / scale_m
    tau = c * c if c <= 1.0 else 2.0 * c - 1.0
    cost = weight * (rho - tau) * inlier.to(rho.dtype)
    covered = ~pixels.ring

    cost_image = torch.zeros(H * W, dtype=torch.float32, device=device)
    cost_image[pixels.pix[covered]] = cost[covered]
    loss = float(cost_image.sum())

    g_z = weight * drho / scale_m * (inlier & covered).to(drho.dtype)
    grad = _interior_gradient(f, g_z)
    if bool(pixels.ring.any()):
        grad = grad + _ring_gradient(f, cost)
    return loss, grad


@dataclass(frozen=True)
class _Surface:
    """One iteration's render as the depth term reads it: the dilated pixels, the poses T (N, 4, 4) and focal
    lengths as float32 tensors, the flat rendered instance (int32) and depth (metres) images, and per dilated
    pixel its camera-frame surface point (ring pixels: the in-mask neighbour's): ``RX`` the rotated object point
    (three tensors), ``xc, yc, zc`` the camera point and ``inv_z`` 1 / zc."""

    pixels: DilatedPixels
    T: torch.Tensor
    fx: torch.Tensor
    fy: torch.Tensor
    inst_flat: torch.Tensor
    zR_flat: torch.Tensor
    RX: list[torch.Tensor]
    xc: torch.Tensor
    yc: torch.Tensor
    zc: torch.Tensor
    inv_z: torch.Tensor


def _surface(gbuf, pixels: DilatedPixels, T_cam_obj, K, device: torch.device) -> _Surface:
    T = _as_tensor(T_cam_obj, device, torch.float32).reshape(-1, 4, 4)
    N = T.shape[0]
    Kt = _as_tensor(K, device, torch.float32)
    inst_flat = _as_tensor(gbuf.inst, device, torch.int32).reshape(-1)
    zR_flat = _as_tensor(gbuf.depth, device, torch.float32).reshape(-1)
    obj = pixels.obj
    Rg = T[:, :3, :3].reshape(N, 9).T.contiguous().index_select(1, obj)
    tg = T[:, :3, 3].T.contiguous().index_select(1, obj)
    X = pixels.xyz.T.contiguous()
    RX = [Rg[3 * i] * X[0] + Rg[3 * i + 1] * X[1] + Rg[3 * i + 2] * X[2] for i in range(3)]
    xc, yc, zc = RX[0] + tg[0], RX[1] + tg[1], RX[2] + tg[2]
    inv_z = 1.0 / zc.clamp(min=1e-6)
    return _Surface(pixels, T, Kt[0, 0], Kt[1, 1], inst_flat, zR_flat, RX, xc, yc, zc, inv_z)


def _interior_gradient(f: _Surface, g_z: torch.Tensor) -> torch.Tensor:
    """Interior rule at covered inlier pixels: dz_R/dX_cam = e_z − J_projᵀ ∇z_R (own-surface differences);
    ``g_z`` dL/dz per dilated pixel (0 off the covered inliers). The pose gradient (N, 6)."""
    W = f.pixels.width
    (left, right, up, down) = _same_instance_neighbours(f.inst_flat, f.pixels.pix, f.pixels.height, W)
    dx = ((right - left).abs()).clamp(min=1).to(torch.float32)
    dy = ((down - up).abs() // W).clamp(min=1).to(torch.float32)
    gx = (f.zR_flat[right] - f.zR_flat[left]) / dx
    gy = (f.zR_flat[down] - f.zR_flat[up]) / dy
    ja, jb = f.fx * gx * f.inv_z, f.fy * gy * f.inv_z
    g_cam = (-g_z * ja, -g_z * jb, g_z * (1.0 + (ja * f.xc + jb * f.yc) * f.inv_z))
    return point_gradient_to_pose(g_cam, f.RX, f.pixels.obj, f.T, f.T.shape[0])


def _ring_gradient(f: _Surface, cost: torch.Tensor) -> torch.Tensor:
    """Silhouette rule at the dilation ring: covering ring pixel p would cost cost(p) (its own observed depth
    against the in-mask neighbour's surface point); the object's coverage m_o moves with the image,
    dm_o(p)/dd = −∇m_o(p) (central differences), so dL/dd = −cost(p) ∇m_o(p). The pose gradient (N, 6)."""
    H, W, ring, obj = f.pixels.height, f.pixels.width, f.pixels.ring, f.pixels.obj
    pix, o = f.pixels.pix[ring], obj[ring] + 1
    x = pix % W
    m = lambda q: (f.inst_flat[q] == o).to(torch.float32)  # noqa: E731
    gxm = 0.5 * (m(torch.where(x < W - 1, pix + 1, pix)) - m(torch.where(x > 0, pix - 1, pix)))
    gym = 0.5 * (m(torch.where(pix < (H - 1) * W, pix + W, pix)) - m(torch.where(pix >= W, pix - W, pix)))
    gu, gv = -cost[ring] * gxm, -cost[ring] * gym
    iz = f.inv_z[ring]
    a, b = f.fx * gu * iz, f.fy * gv * iz
    ring_cam = (a, b, -(a * f.xc[ring] + b * f.yc[ring]) * iz)
    return point_gradient_to_pose(ring_cam, [v[ring] for v in f.RX], obj[ring], f.T, f.T.shape[0])


def downsample_depth(depth: torch.Tensor, scale: int) -> torch.Tensor:
    """(H, W) depth metres (0 = no reading) -> (H/scale, W/scale): the mean of each block's readings, 0 where
    a block has none (missing pixels never pull the mean towards 0)."""
    if scale == 1:
        return depth
    d = depth.to(torch.float32)[None, None]
    total = F.avg_pool2d(d, scale)
    count = F.avg_pool2d((d > 0).to(torch.float32), scale)
    return torch.where(count > 0, total / count.clamp(min=1e-12), torch.zeros_like(total))[0, 0]


def as_depth_tensor(depth_obs, device) -> torch.Tensor:
    """Observed depth (H, W) numpy or torch, metres -> float32 torch on ``device``; NaN / negative -> 0 (missing)."""
    d = _as_tensor(
        np.asarray(depth_obs) if not isinstance(depth_obs, torch.Tensor) else depth_obs, device, torch.float32
    )
    if d.ndim != 2:
        raise ValueError(f"depth_obs must be (H, W) metres, got shape {tuple(d.shape)}")
    return torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))
