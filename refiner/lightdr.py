"""LightDR: screen-space gradients of a rendered image with respect to each object's pose.

OpenDR-style approximation (paper section IV) with the two LightDR corrections:

1. **Occlusion test** — a pixel of object A is *invalid* when a 3×3 neighbour belongs to another
   non-background object that is closer to the camera (A's pixel lies on the far side of an occlusion
   edge; moving A there uncovers/covers A itself, not the occluder). Its gradient is zeroed.
2. **One-pixel mask dilation, per object** — a pixel outside an object's mask joins it when a 3×3
   neighbour is inside and the pixel's whole 3×3 window is valid; the ring pixel takes the object
   coordinates of its first in-mask neighbour in :data:`NEIGHBOUR_OFFSETS` order. The central difference
   spreads a silhouette step over two pixels (one in, one out); together they give the full step.

Per pixel ``p`` of object ``o``'s dilated mask, with object coordinates ``X`` and camera coordinates
``X_c = R_o X + t_o`` (true depth ``z``):

    dL/dδ_o += dL/dI(p) · (−∇I(p)) · J_proj(X_c) · R_o [ I3 | −[X]× ]

where ``∇I`` are central differences ``[-1, 0, 1] / 2`` in pixels, ``J_proj = [[fx/z, 0, −fx·x/z²],
[0, fy/z, −fy·y/z²]]`` the pinhole Jacobian, and ``δ = (a, b, c, α, β, γ)`` the right-multiplied
(object-frame) linearised pose ``T = T0 · [[1,−γ,β,a],[γ,1,−α,b],[−β,α,1,c],[0,0,0,1]]``
(translation in metres first, then rotation in radians).

Everything is torch, batch-first, vectorised over pixels; only the pixels of the dilated masks are
gathered (sparse flat indices). Works on CPU and CUDA tensors (the device of ``image`` is used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from refiner.geometry import orthonormalize

NEIGHBOUR_OFFSETS: tuple[tuple[int, int], ...] = (
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
)
"""The 8 neighbours ``(dy, dx)`` in raster order; ring pixels copy the first in-mask one in this order."""


@dataclass
class DilatedPixels:
    """Sparse list of the pixels of all objects' dilated masks (a pixel may appear once per object).

    ``pix`` (P,) int64 flat pixel index ``y * W + x``; ``obj`` (P,) int64 0-based object index (=
    ``inst - 1``); ``xyz`` (P, 3) float32 object coordinates (metres; copied from a neighbour for ring
    pixels); ``valid`` (P,) bool occlusion-test result (False → gradient zeroed); ``ring`` (P,) bool
    True for the pixels added by the dilation. ``height``, ``width`` give the image size.
    """

    pix: torch.Tensor
    obj: torch.Tensor
    xyz: torch.Tensor
    valid: torch.Tensor
    ring: torch.Tensor
    height: int
    width: int


def _as_tensor(x, device=None, dtype=None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=device if device is not None else x.device, dtype=dtype or x.dtype)
    return torch.as_tensor(np.ascontiguousarray(x), device=device, dtype=dtype)


def _neighbour_offsets(Wp: int, device) -> torch.Tensor:
    """Flat offsets (8,) of :data:`NEIGHBOUR_OFFSETS` in an image of padded width ``Wp``."""
    return torch.tensor([dy * Wp + dx for dy, dx in NEIGHBOUR_OFFSETS], device=device)


def image_gradients(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences ``[-1, 0, 1] / 2`` of ``image`` (C, H, W) -> (dI/dx, dI/dy), each (C, H, W),
    in intensity per pixel. At the image border the missing neighbour is replaced by the pixel itself
    (replicate padding, i.e. a half one-sided difference)."""
    p = F.pad(image[None], (1, 1, 1, 1), mode="replicate")[0]
    gx = 0.5 * (p[:, 1:-1, 2:] - p[:, 1:-1, :-2])
    gy = 0.5 * (p[:, 2:, 1:-1] - p[:, :-2, 1:-1])
    return gx, gy


@dataclass
class _Boundary:
    """Pixels whose 3×3 window (zero-padded) is not uniform in ``inst``, with their neighbourhoods."""

    pix: torch.Tensor  # (S,) flat index y * W + x
    q: torch.Tensor  # (S,) flat index in the 1-px padded image
    own: torch.Tensor  # (S,) int32 instance id
    nb: torch.Tensor  # (S, 8) int32 neighbour instance ids (0 outside the image)
    invalid: torch.Tensor  # (S,) bool occlusion test failed
    invalid_pad: torch.Tensor  # (H+2, W+2) bool dense occlusion-invalid mask, padded


def _boundary(inst: torch.Tensor, depth: torch.Tensor) -> _Boundary:
    """Sparse occlusion test on the pixels that have a 3×3 neighbour of another instance."""
    H, W = inst.shape
    Wp = W + 2
    inst_p = F.pad(inst.to(torch.int32), (1, 1, 1, 1))
    # 3x3 window non-uniform <=> some row of 3 not constant, or the centre column not constant.
    eh = inst_p[:, 1:] != inst_p[:, :-1]  # (H+2, W+1)
    row = eh[:, :-1] | eh[:, 1:]  # (H+2, W): row window at column x not constant
    ev = inst_p[1:, 1:-1] != inst_p[:-1, 1:-1]  # (H+1, W)
    nonuniform = row[:-2] | row[1:-1] | row[2:] | ev[:-1] | ev[1:]
    pix = torch.nonzero(nonuniform.reshape(-1)).squeeze(1)
    q = (pix // W + 1) * Wp + (pix % W + 1)
    nbq = q[:, None] + _neighbour_offsets(Wp, inst.device)[None, :]
    inst_pf = inst_p.reshape(-1)
    own, nb = inst_pf[q], inst_pf[nbq]
    depth_pf = F.pad(depth.to(torch.float32), (1, 1, 1, 1), value=float("inf")).reshape(-1)
    closer_other = (nb > 0) & (nb != own[:, None]) & (depth_pf[nbq] < depth_pf[q][:, None])
    invalid = (own > 0) & closer_other.any(dim=1)
    invalid_pad = torch.zeros((H + 2) * Wp, dtype=torch.bool, device=inst.device)
    invalid_pad[q[invalid]] = True
    return _Boundary(pix, q, own, nb, invalid, invalid_pad.reshape(H + 2, Wp))


def occlusion_valid(inst: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Occlusion test. ``inst`` (H, W) int (0 = background, i+1 = object i), ``depth`` (H, W) metres.

    Returns bool (H, W): False for a pixel of object A having a 3×3 neighbour of another non-background
    object with smaller depth (A's pixel is on the far side of an occlusion edge); background is True.
    """
    return ~_boundary(inst, depth).invalid_pad[1:-1, 1:-1]


def _pixels(inst: torch.Tensor, bd: _Boundary, xyz_obj: torch.Tensor) -> DilatedPixels:
    H, W = inst.shape
    Wp = W + 2
    device = inst.device
    inst_flat = inst.reshape(-1)
    xyz_flat = xyz_obj.reshape(-1, 3).to(torch.float32)

    in_pix = torch.nonzero(inst_flat > 0).squeeze(1)
    in_obj = inst_flat[in_pix].to(torch.int64) - 1
    valid_in = ~bd.invalid_pad[1:-1, 1:-1].reshape(-1)[in_pix]

    # Ring candidates: boundary pixels whose whole 3x3 window passed the occlusion test.
    offs = _neighbour_offsets(Wp, device)
    inv_pf = bd.invalid_pad.reshape(-1)
    window_ok = ~(bd.invalid | inv_pf[bd.q[:, None] + offs[None, :]].any(dim=1))
    nb = bd.nb
    take = window_ok[:, None] & (nb > 0) & (nb != bd.own[:, None])
    # Keep only the first neighbour (in NEIGHBOUR_OFFSETS order) of each distinct object.
    same = nb[:, :, None] == nb[:, None, :]
    earlier = torch.ones(8, 8, dtype=torch.bool, device=device).tril(-1)  # [k, j]: j < k
    take &= ~(same & earlier).any(dim=2)
    s, k = torch.nonzero(take, as_tuple=True)
    ring_pix = bd.pix[s]
    ring_obj = nb[s, k].to(torch.int64) - 1
    flat_offs = torch.tensor([dy * W + dx for dy, dx in NEIGHBOUR_OFFSETS], device=device)
    src = ring_pix + flat_offs[k]  # the neighbour is inside the image (it is an object pixel)

    pix = torch.cat([in_pix, ring_pix])
    return DilatedPixels(
        pix=pix,
        obj=torch.cat([in_obj, ring_obj]),
        xyz=xyz_flat.index_select(0, torch.cat([in_pix, src])),
        valid=torch.cat([valid_in, torch.ones_like(ring_pix, dtype=torch.bool)]),
        ring=torch.cat([torch.zeros_like(in_pix, dtype=torch.bool), torch.ones_like(ring_pix, dtype=torch.bool)]),
        height=H,
        width=W,
    )


def dilated_pixels(inst, valid, xyz_obj) -> DilatedPixels:
    """Sparse per-object dilated masks (see module doc): ``inst`` (H, W) int, ``valid`` (H, W) bool (e.g.
    from :func:`occlusion_valid`), ``xyz_obj`` (H, W, 3) float object coordinates. Returns
    :class:`DilatedPixels`, in-mask pixels first (raster order), then the ring pixels."""
    H, W = inst.shape
    bd = _boundary(inst, torch.zeros((H, W), device=inst.device))  # neighbourhoods only
    invalid_pad = F.pad(~valid.to(torch.bool), (1, 1, 1, 1))
    bd.invalid_pad = invalid_pad
    bd.invalid = invalid_pad.reshape(-1)[bd.q]
    return _pixels(inst, bd, xyz_obj)


def dilate_masks(inst, valid, xyz_obj, num_objects: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense view of :func:`dilated_pixels`: per-object dilated masks (N, H, W) bool and their object
    coordinates (N, H, W, 3) (zero outside each mask). ``N`` = ``num_objects`` or ``inst.max()``."""
    dp = dilated_pixels(inst, valid, xyz_obj)
    H, W = inst.shape
    N = int(inst.max()) if num_objects is None else num_objects
    masks = torch.zeros((N, H * W), dtype=torch.bool, device=inst.device)
    xyz = torch.zeros((N, H * W, 3), dtype=torch.float32, device=inst.device)
    masks[dp.obj, dp.pix] = True
    xyz[dp.obj, dp.pix] = dp.xyz
    return masks.reshape(N, H, W), xyz.reshape(N, H, W, 3)


def gbuffer_pixels(gbuf, device=None, occlusion_test: bool = True) -> DilatedPixels:
    """Occlusion test + dilation of a G-buffer (``inst``, ``depth``, ``xyz_obj`` numpy or torch).
    ``occlusion_test=False`` treats every pixel as valid (plain OpenDR edge handling; for comparisons)."""
    inst = _as_tensor(gbuf.inst, device, torch.int32)
    xyz = _as_tensor(gbuf.xyz_obj, device, torch.float32)
    if not occlusion_test:
        return dilated_pixels(inst, torch.ones(inst.shape, dtype=torch.bool, device=inst.device), xyz)
    return _pixels(inst, _boundary(inst, _as_tensor(gbuf.depth, device, torch.float32)), xyz)


def _channels_last(image: torch.Tensor) -> torch.Tensor:
    """(C, H, W) -> (H*W, C) (free when ``image`` is a permuted view of an H×W×C tensor)."""
    C, H, W = image.shape
    return image.permute(1, 2, 0).reshape(H * W, C)


def sparse_image_gradients(image: torch.Tensor, pix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`image_gradients` evaluated only at flat pixel indices ``pix`` (P,) -> (gx, gy), each (P, C)
    contiguous. A channels-last image gathers rows; a channels-first one (e.g. a ``torch.cat`` of images)
    differences each channel's contiguous plane (a row gather there would stride by H*W per channel)."""
    C, H, W = image.shape
    x = pix % W
    left = pix - (x > 0).to(pix.dtype)
    right = pix + (x < W - 1).to(pix.dtype)
    up = torch.where(pix >= W, pix - W, pix)
    down = torch.where(pix < (H - 1) * W, pix + W, pix)
    flat = _channels_last(image)
    if flat.is_contiguous() or C == 1:
        gx = 0.5 * (flat.index_select(0, right) - flat.index_select(0, left))
        gy = 0.5 * (flat.index_select(0, down) - flat.index_select(0, up))
        return gx, gy
    planes = image.reshape(C, H * W)  # channels-first: differences per plane, one transpose each
    gx = (0.5 * (planes.index_select(1, right) - planes.index_select(1, left))).T.contiguous()
    gy = (0.5 * (planes.index_select(1, down) - planes.index_select(1, up))).T.contiguous()
    return gx, gy


def pose_gradient_from_pixels(
    pixels: DilatedPixels,
    image: torch.Tensor,
    dL_at_pix: torch.Tensor,
    T_cam_obj,
    K,
    num_objects: int | None = None,
) -> torch.Tensor:
    """Core of :func:`pose_gradient` on a sparse pixel list.

    ``image`` (C, H, W) the rendered image; ``dL_at_pix`` (P, C) the loss gradient with respect to it at
    ``pixels.pix``; ``T_cam_obj`` (N, 4, 4); ``K`` (3, 3). Returns dL/dδ (N, 6) float32 on image's device.
    """
    device = image.device
    T = _as_tensor(T_cam_obj, device, torch.float32)
    Kt = _as_tensor(K, device, torch.float32)
    N = T.shape[0] if num_objects is None else num_objects
    fx, fy = Kt[0, 0], Kt[1, 1]

    gx, gy = sparse_image_gradients(image, pixels.pix)
    # Moving the image content by d gives I'(p) = I(p - d), so dI/dd = -grad I.
    keep = pixels.valid.to(gx.dtype)
    gu = -(dL_at_pix * gx).sum(1) * keep
    gv = -(dL_at_pix * gy).sum(1) * keep

    # Channel-first (k, P) rows below: every op is a contiguous 1-D op over the pixels.
    obj = pixels.obj
    Rg = T[:, :3, :3].reshape(N, 9).T.contiguous().index_select(1, obj)  # (9, P) row-major R_o
    tg = T[:, :3, 3].T.contiguous().index_select(1, obj)  # (3, P)
    X = pixels.xyz.T.contiguous()  # (3, P) object coordinates
    RX = [Rg[3 * i] * X[0] + Rg[3 * i + 1] * X[1] + Rg[3 * i + 2] * X[2] for i in range(3)]  # R_o X
    xc, yc, zc = RX[0] + tg[0], RX[1] + tg[1], RX[2] + tg[2]
    inv_z = 1.0 / zc.clamp(min=1e-6)
    # dL/dX_cam = J_proj^T (gu, gv) with the pinhole Jacobian at the true depth z.
    a = fx * gu * inv_z
    b = fy * gv * inv_z
    c = -(a * xc + b * yc) * inv_z
    return point_gradient_to_pose((a, b, c), RX, obj, T, N)


def point_gradient_to_pose(g_cam, RX, obj: torch.Tensor, T: torch.Tensor, N: int) -> torch.Tensor:
    """Sum per-pixel dL/dX_cam over each object's pixels and map it to dL/dδ (N, 6).

    ``g_cam`` three (P,) tensors dL/dX_cam (camera-frame x, y, z), ``RX`` three (P,) tensors ``R_o X``
    (camera-frame offset of the pixel's surface point from the object origin, metres), ``obj`` (P,) object
    index, ``T`` (N, 4, 4) torch poses. dX_cam/dδ = R_o [I | −[X]×]: translation part R_oᵀ g, rotation part
    X × (R_oᵀ g) = R_oᵀ ((R_o X) × g).
    """
    a, b, c = g_cam
    rows = torch.stack([a, b, c, RX[1] * c - RX[2] * b, RX[2] * a - RX[0] * c, RX[0] * b - RX[1] * a])
    acc = torch.zeros((6, N), dtype=rows.dtype, device=rows.device)
    acc.index_add_(1, obj, rows)
    Rt = T[:, :3, :3].transpose(1, 2).to(rows.dtype)
    acc = acc.T
    return torch.cat([(Rt @ acc[:, :3, None])[..., 0], (Rt @ acc[:, 3:, None])[..., 0]], 1)


def pose_gradient(
    gbuf,
    image: torch.Tensor,
    dL_dimage: torch.Tensor,
    T_cam_obj,
    K,
    *,
    occlusion_test: bool = True,
) -> torch.Tensor:
    """dL/dδ (N, 6) for every object of a G-buffer (``inst``, ``depth``, ``xyz_obj``; numpy or torch).

    ``image`` (C, H, W): what was rendered (features, or RGB for the render-abstraction variant);
    ``dL_dimage`` (C, H, W): the loss gradient with respect to it; ``T_cam_obj`` (N, 4, 4) the poses the
    G-buffer was rendered with (metres); ``K`` (3, 3) pixels. δ = (a, b, c, α, β, γ), see module doc.
    ``occlusion_test=False`` disables the occlusion edge handling (plain OpenDR behaviour).
    """
    pixels = gbuffer_pixels(gbuf, image.device, occlusion_test)
    dl = _channels_last(dL_dimage).index_select(0, pixels.pix)
    return pose_gradient_from_pixels(pixels, image, dl, T_cam_obj, K, num_objects=len(T_cam_obj))


def delta_matrix(delta) -> np.ndarray:
    """Linearised pose increments (N, 6) (a, b, c, α, β, γ) -> (N, 4, 4)
    ``[[1,−γ,β,a],[γ,1,−α,b],[−β,α,1,c],[0,0,0,1]]`` (not orthonormal)."""
    d = np.asarray(delta, dtype=np.float64).reshape(-1, 6)
    a, b, c, al, be, ga = d.T
    one, zero = np.ones_like(a), np.zeros_like(a)
    M = np.stack(
        [one, -ga, be, a, ga, one, -al, b, -be, al, one, c, zero, zero, zero, one],
        axis=-1,
    )
    return M.reshape(-1, 4, 4)


def apply_delta(T_cam_obj, delta):
    """T ← T0 · Δ(δ) for poses (N, 4, 4) and increments (N, 6) (metres, radians), rotation re-orthonormalised
    by SVD with a det = +1 guard. Numpy in → float64 numpy out; torch in → torch out (same dtype/device)."""
    is_torch = isinstance(T_cam_obj, torch.Tensor)
    T0 = T_cam_obj.detach().cpu().double().numpy() if is_torch else np.asarray(T_cam_obj, dtype=np.float64)
    d = delta.detach().cpu().double().numpy() if isinstance(delta, torch.Tensor) else delta
    T = T0.reshape(-1, 4, 4) @ delta_matrix(d)
    T[:, :3, :3] = orthonormalize(T[:, :3, :3])
    T = T.reshape(np.shape(T0))
    if is_torch:
        return torch.as_tensor(T, dtype=T_cam_obj.dtype, device=T_cam_obj.device)
    return T
